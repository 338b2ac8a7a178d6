"""The ``redlink`` command line.

    redlink run [SCENARIO] [--single-process] [--set KEY=VALUE ...] [--bags DIR]
    redlink simulate [SCENARIO] [--set KEY=VALUE ...]      # redlink.runner, no ROS
    redlink record [TOPIC ...] [-o BAG]                    # record a running system
    redlink scenarios                                      # list the shipped scenarios
"""

from __future__ import annotations

import argparse
import json
import sys

import yaml

DEFAULT_SCENARIO = "lecture_4r_B"


def _overrides(pairs):
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise SystemExit(f"redlink: --set expects KEY=VALUE, got {pair!r}")
        key, value = pair.split("=", 1)
        out[key.strip()] = yaml.safe_load(value)
    return out


def _load(args):
    from redlink.config import load_scenario
    from redlink.validation import ParameterError
    try:
        return load_scenario(args.scenario, _overrides(args.set))
    except ParameterError as err:
        print(f"redlink: invalid parameter: {err}", file=sys.stderr)
        raise SystemExit(2)


def _print_summary(summary: dict) -> None:
    for key, value in summary.items():
        if isinstance(value, float):
            value = f"{value:.6g}"
        elif isinstance(value, list) and value and isinstance(value[0], float):
            value = "[" + ", ".join(f"{v:.4g}" for v in value) + "]"
        print(f"  {key}: {value}")


def cmd_run(args) -> int:
    from redlink.analysis.run_summary import bag_run_summary

    from .launcher import launch
    cfg = _load(args)
    mode = "one process" if args.single_process else "separate processes"
    print(f"redlink: running {cfg['scenario.name']} ({mode}, {cfg['sim.mode']})")
    result = launch(cfg, bags_dir=args.bags, single_process=args.single_process, domain_id=args.domain_id,
                    log=lambda s: print("redlink: " + s))
    print(f"redlink: {result.message}; {result.simulated_time:.3g} s simulated in {result.wall_time:.3g} s "
          f"(real-time factor {result.real_time_factor:.3g})")
    if result.bag.exists():
        summary = bag_run_summary(result.bag)
        summary.pop("bag", None)
        _print_summary(summary)
        print(f"redlink: bag {result.bag}")
    return 0 if result.ok else 1


def cmd_simulate(args) -> int:
    from redlink.runner import run, summary
    cfg = _load(args)
    result = run(cfg)
    print(f"redlink: {cfg['scenario.name']} through redlink.runner (no ROS)")
    _print_summary(summary(result))
    if args.json:
        print(json.dumps(summary(result)))
    return 0 if result.ok else 1


def cmd_record(args) -> int:
    import os
    import subprocess
    topics = args.topics or []
    argv = [sys.executable, "-m", "redlink_nodes.recorder", "--ros-args"]
    if args.output:
        argv += ["-p", f"output:={args.output}"]
    if topics:
        argv += ["-p", "topics:=[" + ",".join(topics) + "]"]
    return subprocess.call(argv, env=os.environ.copy())


def cmd_scenarios(args) -> int:
    from redlink.config import load_scenario, shipped_scenarios
    for name in shipped_scenarios():
        cfg = load_scenario(name)
        print(f"{name:28s} {cfg['mechanism.preset']:16s} {cfg['trajectory.kind']:14s} {cfg['resolver.method']}")
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="redlink", description="Optimum motion control of redundant planar arms.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a scenario through the ROS 2 stack and record a bag")
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help="shipped scenario name or YAML file")
    p.add_argument("--single-process", action="store_true", help="compose every node on one executor")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--bags", default="bags", help="where runs are written (default: bags/)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a free one)")
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("simulate", help="run a scenario through redlink.runner in one process, no ROS")
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("record", help="record topics of a running system (Ctrl-C to stop)")
    p.add_argument("topics", nargs="*", help="topics (default: every topic)")
    p.add_argument("-o", "--output", help="bag directory to create")
    p.set_defaults(func=cmd_record)
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=cmd_scenarios)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
