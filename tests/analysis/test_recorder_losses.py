"""What the recorder lost, as ``redlink analyze`` shows it (issue 12).

The recorder writes its losses into metadata.yaml (``custom_data``, key
``redlink.recorder.losses``; tests/ros/test_under_load.py makes a recorder lose messages
and checks the counts). Here: the committed fixture bag with such an entry added, as the
recorder writes it: the metric ``recorder_lost_messages``, the note in the table, and
the bag still readable by rosbags (the metadata is rosbag2's v9, which has the field).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[2]
FIXTURE = ROOT / "bags" / "fixtures" / "fixture_4r_B"


def redlink(*args):
    return subprocess.run([sys.executable, "-m", "redlink_nodes.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


def _with_losses(tmp_path, losses) -> Path:
    from redlink.analysis.loaders import RECORDER_LOSSES_KEY
    bag = tmp_path / "lossy"
    shutil.copytree(FIXTURE, bag)
    meta = bag / "metadata.yaml"
    doc = yaml.safe_load(meta.read_text())
    doc["rosbag2_bagfile_information"]["custom_data"] = {RECORDER_LOSSES_KEY: json.dumps(losses)}
    meta.write_text(yaml.safe_dump(doc, sort_keys=False))
    return bag


def test_analyze_shows_what_the_recorder_lost(tmp_path):
    from redlink.analysis.bag import read_bag
    received = len(read_bag(FIXTURE)["/joint_states"])
    bag = _with_losses(tmp_path, {
        "/joint_states": {"received": received, "lost": 5, "dds_lost": 0, "publishers": 1,
                          "counted_by": "sequence numbers", "missing_ranges": [[10, 14]]},
        "/ee_pose": {"received": received, "lost": 0, "dds_lost": 0, "publishers": 1,
                     "counted_by": "sequence numbers", "missing_ranges": []}})
    assert len(read_bag(bag)["/joint_states"]) == received      # rosbags reads the metadata as before
    j = redlink("analyze", bag, "--json")
    assert j.returncode == 0, j.stderr
    doc = json.loads(j.stdout)
    assert doc["metrics"]["recorder_lost_messages"] == {"/joint_states": 5}
    assert any(f"lost 5 of {received + 5} messages on /joint_states" in n for n in doc["notes"]), doc["notes"]
    t = redlink("analyze", bag)
    assert t.returncode == 0, t.stderr
    assert "recorder_lost_messages./joint_states" in t.stdout or "recorder_lost_messages" in t.stdout
    assert f"note: the recorder lost 5 of {received + 5} messages on /joint_states" in t.stdout, t.stdout


def test_analyze_says_when_the_bag_does_not_tell(tmp_path):
    j = redlink("analyze", FIXTURE, "--json")
    assert j.returncode == 0, j.stderr
    doc = json.loads(j.stdout)
    assert doc["metrics"]["recorder_lost_messages"] is None
    assert any("recorder losses" in s for s in doc["skipped"])
    none_lost = _with_losses(tmp_path, {"/joint_states": {"received": 70, "lost": 0, "dds_lost": 0,
                                                          "publishers": 1, "counted_by": "sequence numbers"}})
    doc = json.loads(redlink("analyze", none_lost, "--json").stdout)
    assert doc["metrics"]["recorder_lost_messages"] == {}
    assert not any("recorder lost" in n for n in doc["notes"])
