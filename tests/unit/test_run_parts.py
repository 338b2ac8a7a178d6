"""``redlink run --nodes``: a run split over launchers on several hosts (issue 16, part 3).

Which processes a part starts, which part owns time, and the one-line refusal of a bad
``--nodes`` (the run across real namespaces is tests/ros/test_multi_host.py)."""

from __future__ import annotations

import pytest

from redlink.config import load_scenario
from redlink.validation import ParameterError
from redlink_nodes.domain_check import CLAIM_NODE, part_claim_name
from redlink_nodes.launcher import COMPOSED, part_of_run


def test_a_part_keeps_the_plan_order_and_knows_whether_it_owns_time():
    cfg = load_scenario("lecture_4r_B")
    part = part_of_run(cfg, ["manipulator_sim", "recorder", "computed_torque_controller"])
    assert part.nodes == ("recorder", "computed_torque_controller", "manipulator_sim")
    assert part.owns_time and part.records
    planner = part_of_run(cfg, ["trajectory_generator", "redundancy_resolver"])
    assert not planner.owns_time and not planner.records
    assert part_of_run(cfg, None) is None


def test_real_time_composed_loop_is_the_part_that_owns_time():
    cfg = load_scenario("lecture_4r_B", {"sim.mode": "realtime"})
    assert part_of_run(cfg, [COMPOSED]).owns_time
    with pytest.raises(ParameterError, match="manipulator_sim"):   # composed: no separate simulator
        part_of_run(cfg, ["manipulator_sim"])


@pytest.mark.parametrize("nodes", [["simulator"], [], ["recorder", "recorder"], ["path_server"]])
def test_bad_nodes_are_refused_naming_the_parameter_and_what_is_allowed(nodes):
    cfg = load_scenario("lecture_4r_B")
    with pytest.raises(ParameterError) as err:
        part_of_run(cfg, nodes)
    text = str(err.value)
    assert "--nodes" in text and "redundancy_resolver, computed_torque_controller" in text, text


def test_single_process_cannot_be_split():
    with pytest.raises(ParameterError, match="single-process"):
        part_of_run(load_scenario("lecture_4r_B"), ["recorder"], single_process=True)


def test_each_part_claims_under_a_name_of_its_own():
    a, b = part_claim_name(("recorder",)), part_claim_name(("manipulator_sim", "computed_torque_controller"))
    assert a != b and a != CLAIM_NODE and a.startswith(CLAIM_NODE)
    assert part_claim_name(("b", "a")) == part_claim_name(("a", "b"))
    assert a.replace("_", "").isalnum()      # a valid ROS node name
