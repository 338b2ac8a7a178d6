"""`redlink record` records the topics of a running system (here: a trajectory generator
started on its own, which publishes its first window of CP targets at once)."""

from __future__ import annotations

from redlink.analysis.bag import read_bag, read_bag_mcap


def test_redlink_record_records_a_running_node(procs, run_dir, wait_until):
    bag = run_dir / "recorded"
    generator = procs.start_python(["-m", "redlink_nodes.trajectory_generator", "--ros-args",
                                    "-p", "trajectory.lookahead:=25", "-p", "trajectory.duration:=1.0"])
    recorder = procs.start_python(["-m", "redlink_nodes.cli", "record", "/cp_target", "-o", str(bag)],
                                  name="redlink_record")
    # The generator's 26 first targets are transient-local: the recorder gets all of them,
    # and its periodic flush (1 s) writes them to the .mcap, which then holds > 2 kB.
    def flushed():
        files = list(bag.glob("*.mcap"))
        return files and files[0].stat().st_size > 2000
    wait_until(flushed, timeout=30, message=lambda: recorder.output())
    assert recorder.stop() == 0, recorder.output()
    generator.stop()
    a = read_bag(bag)["/cp_target"]
    b = read_bag_mcap(bag)["/cp_target"]
    assert len(a) == len(b) == 26
    assert [m.index for _, m in a] == list(range(26))
    assert [m.x for _, m in a] == [m.x for _, m in b]
