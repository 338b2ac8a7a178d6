"""The stack started by hand, as README.md's "Running the nodes by hand" says (issue 13).

Each node is its own process, started in the documented order with the documented
command: the installed executable that ``ros2 run redlink <exe>`` runs
(``<prefix>/lib/redlink/<exe>``), the same scenario file for every node, one run key in
the environment, the recorder with nothing but its output. Nobody stops anything: every
process ends by itself when the simulator's final status says the run is over, with exit
code 0, and the bag holds every message of the run (more steps than the pipeline's
1000-message history, so a recorder that missed the start would show it).
"""

from __future__ import annotations

import sys
from pathlib import Path

from redlink import scenario as sc
from redlink.analysis.bag import read_bag
from redlink.config import load_scenario, to_ros_parameters_yaml
from redlink_nodes.ament_index import PACKAGE
from redlink_nodes.provenance import KEY_ENV

EXE = Path(sys.prefix) / "lib" / PACKAGE
#: README's order: the recorder first, the simulator (which owns time) last.
ORDER = ["recorder", "redundancy_resolver", "computed_torque_controller", "trajectory_generator", "manipulator_sim"]
PER_PERIOD = ["/joint_states", "/ee_pose", "/effort_command", "/controller_state", "/joint_setpoint",
              "/resolver_state", "/cp_target"]


def test_the_documented_commands_run_a_whole_scenario(procs, run_dir, ros_env):
    cfg = load_scenario("lecture_4r_B", {"trajectory.duration": 1.0, "trajectory.hold": 0.1})
    scenario = run_dir / "my_scenario.yaml"
    scenario.write_text(to_ros_parameters_yaml(cfg))
    bag = run_dir / "by_hand"
    env = dict(ros_env, **{KEY_ENV: "0123456789abcdef" * 4})
    started = {}
    for exe in ORDER:
        args = ["-p", f"output:={bag}"] if exe == "recorder" else ["--params-file", str(scenario)]
        started[exe] = procs.start_python([str(EXE / exe), "--ros-args", *args], name=exe, env=env)
    codes = {exe: p.wait(timeout=240) for exe, p in started.items()}
    assert codes == {exe: 0 for exe in ORDER}, "\n".join(p.output() for p in started.values())
    for exe, p in started.items():
        if exe != "manipulator_sim":   # each says once why it stopped
            text = p.stdout() + p.stderr()
            said = [line for line in text.splitlines() if "the run is over (manipulator_sim: finished)" in line]
            assert len(said) == 1, (exe, text)

    steps = sc.step_count(cfg, sc.build_trajectory(cfg))
    assert steps == 1100
    counts = {t: len(v) for t, v in read_bag(bag).items()}
    for topic in PER_PERIOD:
        assert counts.get(topic) == steps, (topic, counts)
    every = cfg["sim.clock_every"]
    assert counts.get("/clock") == len(set(range(0, steps, every)) | {steps - 1}), counts
