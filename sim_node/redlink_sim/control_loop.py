"""``realtime_control_loop``: the simulator and the computed-torque controller composed in
one process, with one real-time thread (real-time mode).

The two nodes are the same classes as ``manipulator_sim`` and
``computed_torque_controller``, on one EventsExecutor, still talking over their topics
(``/joint_states`` out, ``/effort_command`` back; Fast DDS delivers between nodes of one
process in the publishing thread). The difference is who runs the period: the thread
that spins the executor also runs the simulator's real-time loop, spinning until each
deadline. A period is then one wake-up (the deadline) followed by the state, the
controller's answer and its arrival, all in this thread; in separate processes it is
four wake-ups in a chain across two processes (the simulator's clock thread, the
controller's DDS thread and executor, the simulator's executor), each of which the
virtual machine can delay. This is the shape of ros2_control, whose controller manager
runs the hardware interface and the controllers in one real-time loop.

The launcher starts this process instead of the two separate ones when
``sim.mode: realtime`` and ``sim.realtime_loop: composed`` (the default), and in lockstep
when ``sim.lockstep_loop: composed`` (not the default): the executor then spins as usual,
and each state reaches the controller and its torque the simulator inside the process,
the two hops across processes of every period gone (the same bags bit for bit).
"""

from __future__ import annotations

import time

from redlink_nodes.base import spin_nodes
from redlink_nodes.computed_torque_controller import ComputedTorqueControllerNode

from .manipulator_sim import ManipulatorSim


#: Passes over the ready events once the deadline has passed, while the state still waits
#: for its answer: the state's delivery to the controller and the torque's back are one
#: event each, a setpoint or two may be queued before them.
LATE_PASSES = 8


def spin_until(executor, deadline: float, stopped, sim: ManipulatorSim, deferred: list) -> None:
    """Run the executor's events until the ``time.monotonic()`` deadline (or a signal).

    Whatever the controller deferred (its ``/controller_state`` and counters) runs once the
    simulator has the torque, so that the state-to-torque chain holds nothing else.

    A deadline already past (the loop overran: a host stall, a slow period) still gets a
    few passes over the events that are ready, while the state published last waits for
    its answer: the controller is in this thread, and its answer, late (counted missed and
    late), is the torque for the state that is, where a held one is not. Without them an
    overrunning loop never ran the controller until it had caught up, every period of the
    catch-up was missed, and after ``sim.command_hold`` the simulator braked the arm (with
    the controller's former scan of its setpoints making a period about as long as the
    period, goals tracked to 0.2-0.4 m; docs/performance.md, "A standing stack's CPU").
    """
    while not stopped():
        if deferred and not sim.awaiting:
            run_deferred(deferred)
        left = deadline - time.monotonic()
        if left <= 0:
            break
        executor.spin_once(timeout_sec=left)
    for _ in range(LATE_PASSES):
        if not sim.awaiting or stopped():
            break
        executor.spin_once(timeout_sec=0.0)
    if deferred and not sim.awaiting:     # else they would pile up while the loop catches up
        run_deferred(deferred)


def run_deferred(deferred: list) -> None:
    while deferred:
        deferred.pop(0)()


def run(executor, nodes, stopped) -> None:
    """Spin until the answer to state 0 starts the clock, then run the periods here."""
    sim, controller = nodes
    deferred: list = []
    if not sim.lockstep:
        controller.defer = deferred.append
    while sim.context.ok() and not sim.done and not stopped() and not sim.realtime_running:
        executor.spin_until_future_complete(sim.realtime_started, timeout_sec=0.1)
    if sim.realtime_running and not sim.done and not stopped():
        sim.run_realtime_loop(wait_until=lambda deadline: spin_until(executor, deadline, stopped, sim, deferred),
                              keep_going=lambda: not stopped())
    run_deferred(deferred)
    controller.defer = None
    # Lockstep, or the last acknowledgements after the loop: spin until done or a signal.
    while sim.context.ok() and not sim.done and not stopped():
        executor.spin_until_future_complete(sim.done_future, timeout_sec=0.1)


def main(args=None) -> int:
    return spin_nodes([lambda: ManipulatorSim(loop_in_thread=False), ComputedTorqueControllerNode], args, run=run)


if __name__ == "__main__":
    raise SystemExit(main())
