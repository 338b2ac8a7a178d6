"""The ``redlink`` command line.

    redlink run [SCENARIO] [--single-process] [--set KEY=VALUE ...] [--bags DIR] [--dds-interface ADDR] [--nodes LIST]
                [--namespace NS] [--domain-id N]                # NS: a whole arm under /NS
    redlink up [SCENARIO] [--record] [--domain-id N] [--namespace NS] [--set KEY=VALUE ...]
                                                           # a standing stack, real time, until Ctrl-C
    redlink goal line --to X Y --duration D [--posture linear --phi-end P]   # one goal to it
    redlink goal lecture B --duration 4                    # (redlink_nodes.goal_client: all options)
    redlink simulate [SCENARIO] [--set KEY=VALUE ...]      # redlink.runner, no ROS
    redlink record [TOPIC ...] [-o BAG]                    # record a running system
    redlink scenarios                                      # list the shipped scenarios
    redlink analyze BAG [--json [F]] [--csv [F]] [--plots DIR] [--report F.html]
    redlink compare BAG BAG ... [--json [F]] [--csv [F]] [--plots DIR] [--report F.html]
    redlink experiment NAME [--no-ros] [--out DIR] [--json]   # max-manipulability, cp-control, ...
    redlink play BAG [--rate R] [--topics T ...] [--loop]     # replay a bag onto live topics
    redlink param dump NODE [-o FILE]                        # a running node's parameters, as ros2 param dump
    redlink view [BAG] [--domain-id N] [--namespace NS] [--rate HZ] [--port P]   # the arm in Foxglove

Exit codes of run: 0 finished; 2 bad input; 3 diverged; 4 stalled; 5 a node died (or the
disk filled); 6 tracking impossible; 130 interrupted (docs/interfaces.md).
Exit codes of analyze/compare: 0 every metric computed; 1 analysed with something wrong
with the input (truncated bag, missing topics: the message says what was skipped);
2 nothing could be analysed (no such bag, not a bag, corrupted, no usable topic).
"""

from __future__ import annotations

import argparse
import json
import sys

import yaml

DEFAULT_SCENARIO = "lecture_4r_B_posture"  # the lecture's improved method (§4.5): smooth joints


def _bad_input(err) -> SystemExit:
    """Every bad input of the CLI: one line on stderr, exit code 2."""
    print(f"redlink: invalid parameter: {' '.join(str(err).split())}", file=sys.stderr)
    return SystemExit(2)


class _Parser(argparse.ArgumentParser):
    """argparse with its errors on one line (no usage block), exit code 2 as argparse's."""

    def error(self, message):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _overrides(pairs):
    from redlink.validation import ParameterError
    out = {}
    for pair in pairs or []:
        if "=" not in pair:
            raise _bad_input(ParameterError("--set", pair, "KEY=VALUE, e.g. controller.omega_n=20"))
        key, value = pair.split("=", 1)
        try:
            out[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError as err:
            raise _bad_input(ParameterError(key.strip(), value, f"a YAML value, e.g. 1.5, [1, 2] or a name "
                                                                f"({getattr(err, 'problem', None) or 'not YAML'})"))
    return out


def _load(args):
    from redlink.config import load_scenario
    from redlink.validation import ParameterError
    try:
        return load_scenario(args.scenario, _overrides(args.set))
    except ParameterError as err:
        raise _bad_input(err)
    except OSError as err:   # an unreadable scenario file
        raise _bad_input(ParameterError("scenario", args.scenario, f"a readable YAML file ({err.strerror})"))


#: Longer lists are printed as their first and last entries and their length: a 1000-link
#: arm's torque peaks or final configuration would fill a screen (--json has them all).
SUMMARY_LIST_MAX = 12


def _short_list(items: list) -> str:
    if len(items) <= SUMMARY_LIST_MAX:
        return "[" + ", ".join(items) + "]"
    return "[" + ", ".join(items[:4]) + ", …, " + ", ".join(items[-2:]) + f"] ({len(items)} values)"


def _print_summary(summary: dict) -> None:
    for key, value in summary.items():
        if isinstance(value, float):
            value = f"{value:.6g}"
        elif isinstance(value, list) and value and isinstance(value[0], float):
            value = _short_list([f"{v:.4g}" for v in value])
        elif isinstance(value, dict):     # the simulator's status values: a configuration comes as a string
            value = {k: _short_list(v[1:-1].split(", ")) if isinstance(v, str) and v.startswith("[")
                     and v.endswith("]") and v.count(",") >= SUMMARY_LIST_MAX else v for k, v in value.items()}
        print(f"  {key}: {value}")


def cmd_run(args) -> int:
    from redlink.analysis.run_summary import bag_run_summary

    from .launcher import composed_loop, launch
    cfg = _load(args)
    if args.domain_id is not None:
        from redlink.validation import ParameterError

        from .ros_env import DOMAIN_ID_MAX, DOMAIN_ID_MIN
        if not DOMAIN_ID_MIN <= args.domain_id <= DOMAIN_ID_MAX:
            raise _bad_input(ParameterError("--domain-id", args.domain_id,
                                            f"an integer in [{DOMAIN_ID_MIN}, {DOMAIN_ID_MAX}] (the ROS_DOMAIN_IDs "
                                            f"whose Fast DDS ports do not collide on Linux)"))
    mode = "one process" if args.single_process else "separate processes"
    if not args.single_process and composed_loop(cfg):
        mode += ", simulator + controller in one"
    arm = f", namespace {args.namespace}" if args.namespace else ""
    print(f"redlink: running {cfg['scenario.name']} ({mode}, {cfg['sim.mode']}{arm})")
    result = launch(cfg, bags_dir=args.bags, single_process=args.single_process, domain_id=args.domain_id,
                    log=lambda s: print("redlink: " + s), dds_interface=args.dds_interface, namespace=args.namespace,
                    nodes=None if args.nodes is None else args.nodes.split(","))
    summary = bag_run_summary(result.bag) if result.bag.exists() else None
    loop = (summary or {}).get("sim_values", {}).get("real_time_factor")
    print(f"redlink: {result.message}; {result.simulated_time:.3g} s simulated in {result.wall_time:.3g} s "
          f"(real-time factor {result.real_time_factor:.3g} with start-up"
          + (f", {float(loop):.3g} for the control loop)" if loop else ")"))
    values = (summary or {}).get("sim_values", {})
    if "commands_in_time" in values:
        in_time, missed = int(values["commands_in_time"]), int(values["missed_periods"])
        print(f"redlink: real time: {in_time} of {in_time + missed} periods in time "
              f"({100.0 * in_time / max(in_time + missed, 1):.2f} %; {values.get('late_commands', 0)} late, "
              f"{values.get('overruns', 0)} overruns), latency median {values.get('latency_median_ms', '–')} ms, "
              f"p99 {values.get('latency_p99_ms', '–')} ms, largest {values.get('latency_max_ms', '–')} ms; "
              f"{values.get('realtime_scheduling', '')}")
        if int(values.get("braked_periods", 0)):
            print(f"redlink: real time: the simulator braked the arm for {values['braked_periods']} periods in "
                  f"{values.get('brakes', '?')} stop(s): no command answered for longer than sim.command_hold "
                  f"(a starved or stopped controller); the tracking in those periods is not the controller's")
    if summary is not None:
        summary.pop("bag", None)
        _print_summary(summary)
        print(f"redlink: bag {result.bag}")
    return result.code     # launcher.EXIT_CODES: 0 finished, 3 diverged, 4 stalled, 5 a node died, 130 ...


def cmd_up(args) -> int:
    """A standing stack: the scenario's arm and start, real time, holding until Ctrl-C.

    stdout gets exactly one line, ``ready: holding at q = [...]``, once the path server
    holds; everything else goes to stderr. Exit 130 at Ctrl-C (the bag is kept)."""
    from .launcher import STANDING_TOPICS, launch
    from .ros_env import DOMAIN_ID_MAX, DOMAIN_ID_MIN
    from redlink.validation import ParameterError
    args.set = list(args.set or []) + ["sim.mode=realtime", "sim.standing=true"]
    cfg = _load(args)
    if args.domain_id is not None and not DOMAIN_ID_MIN <= args.domain_id <= DOMAIN_ID_MAX:
        raise _bad_input(ParameterError("--domain-id", args.domain_id,
                                        f"an integer in [{DOMAIN_ID_MIN}, {DOMAIN_ID_MAX}]"))

    def log(text):
        print("redlink: " + text, file=sys.stderr, flush=True)

    def ready(line):
        print(line, flush=True)
    log(f"bringing up {cfg['scenario.name']} (real time, standing" + (", recording" if args.record else "")
        + (f", namespace {args.namespace}" if args.namespace else "") + ")")
    result = launch(cfg, bags_dir=args.bags, domain_id=args.domain_id, record=args.record, log=log,
                    topics=STANDING_TOPICS, namespace=args.namespace, ready=ready)
    log(result.message + (f"; bag {result.bag}" if args.record and result.bag.exists() else ""))
    return result.code


def cmd_goal(args) -> int:
    from .goal_client import run
    return run(args)


def cmd_simulate(args) -> int:
    from redlink.runner import run, summary
    from redlink.validation import ParameterError
    cfg = _load(args)
    try:
        result = run(cfg)
    except ParameterError as err:    # a value only the built mechanism, resolver or controller can check
        raise _bad_input(err)
    if args.json:          # the summary alone, one JSON object, for a pipe (as redlink analyze --json)
        print(json.dumps(summary(result)))
    else:
        print(f"redlink: {cfg['scenario.name']} through redlink.runner (no ROS)")
        _print_summary(summary(result))
    return 0 if result.ok else 1


def cmd_record(args) -> int:
    import os
    topics = args.topics or []
    argv = [sys.executable, "-m", "redlink_nodes.recorder", "--ros-args"]
    if args.output:
        argv += ["-p", f"output:={args.output}"]
    if topics:
        argv += ["-p", "topics:=[" + ",".join(topics) + "]"]
    # Become the recorder: Ctrl-C / SIGTERM then reach it directly and it closes the bag.
    os.execv(sys.executable, argv)


def cmd_scenarios(args) -> int:
    from redlink.config import load_scenario, shipped_scenarios
    for name in shipped_scenarios():
        cfg = load_scenario(name)
        print(f"{name:28s} {cfg['mechanism.preset']:16s} {cfg['trajectory.kind']:14s} {cfg['resolver.method']}")
    return 0


# ------------------------------------------------------------------ analysis
def _emit(text: str, dest) -> None:
    """Print to stdout (dest '-') or write to a file."""
    if dest in (None, "-"):
        sys.stdout.write(text if text.endswith("\n") else text + "\n")
    else:
        import pathlib
        pathlib.Path(dest).parent.mkdir(parents=True, exist_ok=True)
        pathlib.Path(dest).write_text(text)
        print(f"redlink: wrote {dest}", file=sys.stderr)


def _metric_options(args) -> dict:
    return dict(tolerance=args.tolerance, accel_bound=args.accel_bound, jump_window=args.jump_window)


def _load_sources(args, verb: str):
    """RunData of every bag (or of the runner with --scenario); errors as messages."""
    from redlink.analysis.loaders import LoadError, from_run_result, load_bag

    datas, failed = [], []
    if getattr(args, "scenario", None):
        from redlink.runner import run
        cfg = _load(args)
        datas.append(from_run_result(run(cfg)))
    for bag in args.bags:
        try:
            datas.append(load_bag(bag))
        except LoadError as err:
            print(f"redlink {verb}: {err}", file=sys.stderr)
            failed.append(bag)
    return datas, failed


def _finish(verb, metrics, failed) -> int:
    for m in metrics:
        for p in m.problems:
            print(f"redlink {verb}: {p}", file=sys.stderr)
    if not metrics:
        return 2
    return 1 if failed or any(m.problems for m in metrics) else 0


def _goal_window(data, goals, number: int, option: str, verb: str):
    """``data`` cut to goal ``number`` (1: the first accepted) of a standing stack's bag, or
    None after one line naming the option, the value and the goals the bag holds."""
    from redlink.analysis.goals import window
    if not 1 <= number <= len(goals):
        print(f"redlink {verb}: {option} {number} is not allowed: the bag "
              + (f"{data.name} " if verb == "compare" else "") + "holds "
              + (f"goals 1 to {len(goals)}" if goals else "no goal (no /path_events: not a standing stack's)"),
              file=sys.stderr)
        return None
    g = goals[number - 1]
    default = (data.cfg or {}).get("resolver.objective") or data.objective_name
    return window(data, g.t_start, g.t_end, name=f"{data.name} {g.describe()}", objective=g.objective(default))


def cmd_analyze(args) -> int:
    from redlink.analysis.metrics import compute_metrics
    from redlink.analysis.report import format_table, to_csv, to_json_text, write_html

    if not args.bags and not args.scenario:
        print("redlink analyze: give a bag (or --scenario NAME to analyse a runner run)", file=sys.stderr)
        return 2
    if len(args.bags) + bool(args.scenario) > 1:
        print("redlink analyze: one run at a time; use `redlink compare` for several", file=sys.stderr)
        return 2
    datas, failed = _load_sources(args, "analyze")
    if not datas:
        return 2
    data = datas[0]
    goals = []
    if args.bags:
        from redlink.analysis.goals import goal_windows
        goals = goal_windows(args.bags[0])
    if getattr(args, "goal", None) is not None:
        data = _goal_window(data, goals, args.goal, "--goal", "analyze")
        if data is None:
            return 2
        goals = []
    m = compute_metrics(data, **_metric_options(args))
    import contextlib
    import pathlib
    import tempfile
    with contextlib.ExitStack() as stack:
        figures = []
        if args.plots or args.report:
            from redlink.analysis.plots import run_figures
            outdir = pathlib.Path(args.plots) if args.plots else pathlib.Path(
                stack.enter_context(tempfile.TemporaryDirectory(prefix="redlink_fig_")))
            figures = run_figures(data, m, outdir)
            if args.plots:
                print(f"redlink: {len(figures)} figure(s) in {outdir}", file=sys.stderr)
        _print_outputs(args, m, figures, format_table, to_csv, to_json_text, write_html, runs=[data])
    if goals and args.json != "-" and args.csv != "-":
        print(_goal_table(data, goals, args))
    return _finish("analyze", [m], failed)


def _goal_table(data, goals, args) -> str:
    """One row per goal of a standing stack's bag: the metrics of its window (the same code
    as the whole run's), beside what the path server reported."""
    from redlink.analysis.goals import window
    from redlink.analysis.metrics import compute_metrics
    from redlink.analysis.report import format_rows

    rows = []
    for g in goals:
        m = compute_metrics(window(data, g.t_start, g.t_end), **_metric_options(args)).values
        rows.append((g.number, g.goal, g.request.get("kind", "?") + (f" {g.request['lecture']}"
                                                                     if g.request.get("lecture") else ""),
                     g.outcome, f"{g.t_start:.3f}", "-" if g.t_end is None else f"{g.t_end:.3f}",
                     m.get("tracking_error_max_m"), m.get("tracking_error_rms_m"),
                     m.get("velocity_discontinuity_max_jump_rad_s")))
    return "goals (redlink analyze BAG --goal N for one):\n" + format_rows(
        ("goal", "id", "path", "outcome", "from (s)", "to (s)", "tracking max (m)", "tracking rms (m)",
         "largest velocity jump (rad/s)"), rows)


def _print_outputs(args, m, figures, format_table, to_csv, to_json_text, write_html, runs=()) -> None:
    if args.json == "-":
        _emit(to_json_text(m), "-")
    elif args.csv == "-":
        _emit(to_csv(m), "-")
    else:
        print(format_table(m))
    if args.json not in (None, "-"):
        _emit(to_json_text(m), args.json)
    if args.csv not in (None, "-"):
        _emit(to_csv(m), args.csv)
    if args.report:
        write_html(m, figures, args.report, runs=runs)
        print(f"redlink: report {args.report}", file=sys.stderr)


def cmd_compare(args) -> int:
    from redlink.analysis.metrics import compute_metrics
    from redlink.analysis.report import format_compare, to_csv, to_json_text, write_html, _labels

    if len(args.bags) + bool(args.scenario) < 2 and not args.goals:
        print("redlink compare: give at least two runs (bags, or bags and --scenario NAME)", file=sys.stderr)
        return 2
    if args.goals and (len(args.bags) != 1 or args.scenario or args.goal is not None):
        print("redlink compare: --goals N M ... compares goals of one bag (give exactly one; --goal N takes goal N "
              "of each of several)", file=sys.stderr)
        return 2
    if args.goals and len(args.goals) < 2:
        print(f"redlink compare: --goals {' '.join(map(str, args.goals))} is not allowed: at least two goals",
              file=sys.stderr)
        return 2
    datas, failed = _load_sources(args, "compare")
    if not datas:
        return 2
    if (args.goals or args.goal is not None) and failed:
        return 2
    if args.goals or args.goal is not None:
        # Goals of standing stacks' bags: each window is a run of its own for the metrics.
        from redlink.analysis.goals import goal_windows
        sources = [(d, b) for d, b in zip(datas[bool(args.scenario):], args.bags)]
        wanted = [(sources[0], n) for n in args.goals] if args.goals else [(src, args.goal) for src in sources]
        cut = []
        for (d, bag), n in wanted:
            one = _goal_window(d, goal_windows(bag), n, "--goals" if args.goals else "--goal", "compare")
            if one is None:
                return 2
            cut.append(one)
        datas = datas[:bool(args.scenario)] + cut
    ms = [compute_metrics(d, **_metric_options(args)) for d in datas]
    import contextlib
    import pathlib
    import tempfile
    with contextlib.ExitStack() as stack:
        figures = []
        if args.plots or args.report:
            from redlink.analysis.plots import compare_figures
            outdir = pathlib.Path(args.plots) if args.plots else pathlib.Path(
                stack.enter_context(tempfile.TemporaryDirectory(prefix="redlink_fig_")))
            figures = compare_figures(datas, ms, outdir, _labels(ms))
        _print_outputs(args, ms, figures, format_compare, to_csv, to_json_text, write_html, runs=datas)
    return _finish("compare", ms, failed)


def _analysis_parser(p, many: bool) -> None:
    from redlink.analysis.metrics import DEFAULT_ACCEL_BOUND, DEFAULT_JUMP_WINDOW, DEFAULT_TOLERANCE
    p.add_argument("bags", nargs="*", help="bag directories (or .mcap files)" if many else "a bag directory (or .mcap file)")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE",
                   help="the metrics as JSON: on stdout instead of the table, or into FILE")
    p.add_argument("--csv", nargs="?", const="-", metavar="FILE",
                   help="the metrics as CSV: on stdout instead of the table, or into FILE")
    p.add_argument("--plots", metavar="DIR", help="write the figures (PNG) into DIR")
    p.add_argument("--report", metavar="FILE.html", help="one self-contained HTML page (table, the motion animated, "
                   "figures)")
    p.add_argument("--tolerance", type=float, default=DEFAULT_TOLERANCE,
                   help=f"path tolerance of the time ratio (m, default {DEFAULT_TOLERANCE:g})")
    p.add_argument("--accel-bound", type=float, default=DEFAULT_ACCEL_BOUND,
                   help=f"acceleration bound of the velocity-discontinuity test (rad/s^2, default "
                        f"{DEFAULT_ACCEL_BOUND:g})")
    p.add_argument("--jump-window", type=float, default=DEFAULT_JUMP_WINDOW,
                   help=f"window after a discontinuity for the positioning error (s, default {DEFAULT_JUMP_WINDOW:g})")
    p.add_argument("--scenario", help="also/instead analyse this scenario run through redlink.runner (no ROS)")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter of --scenario")


# --------------------------------------------------------------- experiments
def _ros_runner(cfg, bags_dir):
    """Run one scenario through the real stack (multi-process) and return its bag."""
    from .launcher import launch
    result = launch(cfg, bags_dir=bags_dir, log=lambda s: print("redlink: " + s, file=sys.stderr),
                    name=cfg["scenario.name"])
    if not result.ok:
        raise RuntimeError(f"ROS run of {cfg['scenario.name']} failed: {result.message}")
    return result.bag


def cmd_experiment(args) -> int:
    from redlink.analysis.experiments import EXPERIMENTS, run_experiment
    if args.name not in EXPERIMENTS:
        print(f"redlink experiment: unknown experiment {args.name!r}; one of {', '.join(EXPERIMENTS)}",
              file=sys.stderr)
        return 2
    try:
        result = run_experiment(args.name, args.out, ros_runner=None if args.no_ros else _ros_runner,
                                progress=not args.quiet)
    except RuntimeError as err:
        print(f"redlink experiment: {err}", file=sys.stderr)
        return 1
    if args.json:
        print(result.json_text())
    else:
        print(result.text())
    return 0


def cmd_play(args) -> int:
    from .player import main as player_main
    return player_main(args.args)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["play"]:     # everything after `play` belongs to the player (its own --help)
        from .player import main as player_main
        return player_main(argv[1:])
    if argv[:1] == ["view"]:     # the Foxglove view parses its own arguments (redlink_nodes.foxglove_view)
        from .foxglove_view import main as view_main
        return view_main(argv[1:])
    if argv[:2] == ["param", "dump"]:   # ros2 param dump, without the ros2 CLI
        from .param_dump import main as dump_main
        return dump_main(argv[2:])
    parser = _Parser(prog="redlink", description="Optimum motion control of redundant planar arms.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="run a scenario through the ROS 2 stack and record a bag")
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO, help="shipped scenario name or YAML file")
    p.add_argument("--single-process", action="store_true", help="compose every node on one executor")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--bags", default="bags", help="where runs are written (default: bags/)")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID (default: a free one); refused when this arm's nodes already run there")
    p.add_argument("--namespace", default=None, metavar="NS",
                   help="start the whole arm under this ROS namespace (topics /NS/joint_states, its own /NS/clock "
                        "and /NS/diagnostics), so that several arms share one domain")
    p.add_argument("--dds-interface", metavar="ADDRESS|NAME", default=None,
                   help="also open DDS to this interface, for nodes on other hosts (default: loopback and shared "
                        "memory only; or $REDLINK_DDS_INTERFACE)")
    p.add_argument("--nodes", metavar="LIST", default=None,
                   help="start only these of the run's processes (comma-separated, e.g. recorder,manipulator_sim,"
                        "computed_torque_controller); launchers on other hosts start the rest, with the same "
                        "scenario, --domain-id and $REDLINK_RUN_KEY (docs/interfaces.md, Multi-host)")
    p.set_defaults(func=cmd_run)
    p = sub.add_parser("up", help="bring up a standing stack (real time, holding) for goals, until Ctrl-C")
    p.add_argument("scenario", nargs="?", default="lecture_4r_B", help="shipped scenario name or YAML file: the "
                   "arm and its start configuration")
    p.add_argument("--record", action="store_true", help="write one bag for the whole time the stack is up")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a parameter (repeatable)")
    p.add_argument("--bags", default="bags", help="where the bag and the logs are written (default: bags/)")
    p.add_argument("--domain-id", type=int, default=None, help="ROS_DOMAIN_ID (default: a free one, on stderr)")
    p.add_argument("--namespace", default=None, metavar="NS", help="the whole arm under this ROS namespace")
    p.set_defaults(func=cmd_up)
    p = sub.add_parser("goal", help="send one FollowCartesianPath goal to a standing stack and wait for its result")
    from .goal_client import add_arguments
    add_arguments(p)
    p.set_defaults(func=cmd_goal)
    p = sub.add_parser("simulate", help="run a scenario through redlink.runner in one process, no ROS")
    p.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO)
    p.add_argument("--set", action="append", metavar="KEY=VALUE")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object only")
    p.set_defaults(func=cmd_simulate)
    p = sub.add_parser("record", help="record topics of a running system (Ctrl-C to stop)")
    p.add_argument("topics", nargs="*", help="topics (default: every topic)")
    p.add_argument("-o", "--output", help="bag directory to create")
    p.set_defaults(func=cmd_record)
    p = sub.add_parser("scenarios", help="list the shipped scenarios")
    p.set_defaults(func=cmd_scenarios)
    p = sub.add_parser("analyze", help="metrics, figures and a report of a recorded run (no ROS needed)")
    _analysis_parser(p, many=False)
    p.add_argument("--goal", type=int, metavar="N", help="a standing stack's bag (redlink up --record): the "
                   "metrics of its goal N only (1: the first accepted; the table at the end lists them)")
    p.set_defaults(func=cmd_analyze)
    p = sub.add_parser("compare", help="the metrics of several runs side by side")
    _analysis_parser(p, many=True)
    p.add_argument("--goal", type=int, metavar="N", help="standing stacks' bags: goal N of each")
    p.add_argument("--goals", type=int, nargs="+", metavar="N", help="one standing stack's bag: these goals of it, "
                   "side by side")
    p.set_defaults(func=cmd_compare)
    p = sub.add_parser("experiment", help="run one of the seed documents' studies and write its table and figures")
    p.add_argument("name", help="max-manipulability, cp-control, tip-mass, closed-loop-dexterity or actuator-failure")
    p.add_argument("--no-ros", action="store_true",
                   help="everything through redlink.runner/core in this process (no ROS stack runs)")
    p.add_argument("--out", help="output folder (default experiments/<name>/)")
    p.add_argument("--json", action="store_true", help="print the table as JSON on stdout instead of the text table")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_experiment)
    p = sub.add_parser("play", add_help=False, help="replay a recorded bag onto live topics (rclpy)",
                       description="see `redlink play --help`")
    p.add_argument("args", nargs=argparse.REMAINDER)
    p.set_defaults(func=cmd_play)
    p = sub.add_parser("view", add_help=False, help="serve a running stack (or a bag) to Foxglove on its WebSocket "
                       "protocol", description="see `redlink view --help`")
    p.add_argument("args", nargs=argparse.REMAINDER)
    p = sub.add_parser("param", add_help=False, help="param dump NODE: a running node's parameters as a "
                       "--params-file YAML (ros2 param dump)", description="see `redlink param dump --help`")
    p.add_argument("args", nargs=argparse.REMAINDER)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
