"""Command line interface: ``rcm-cosim <subcommand>``.

Each subcommand is a small function ``cmd_<name>(args) -> int`` registered in :func:`build_parser`; it
raises the project's errors, which :func:`rcm_cosim.cli.common.run_command` turns into one line and the
exit status (see :mod:`rcm_cosim.cli.common`).
"""

from __future__ import annotations

import argparse
import math
import sys
import tomllib
from pathlib import Path

from rcm_cosim import __version__, scenario
from rcm_cosim.app import closedloop
from rcm_cosim.app.outdir import RunFolder, check_out
from rcm_cosim.app.progress import ProgressBar
from rcm_cosim.app.sweep import run_sweep
from rcm_cosim.app.table1 import DEFAULT_MASS_SCALE, DEFAULT_SEEDS, EXTRAS, PLANTS
from rcm_cosim.cli.analyse import add_analyse_parser
from rcm_cosim.cli.common import EPILOG, EXIT_OK, UsageError, run_command
from rcm_cosim.cli.exchange import add_exchange_parsers
from rcm_cosim.cli.helptext import Formatter, subparser_kwargs
from rcm_cosim.cli.hints import add_divergence_hint
from rcm_cosim.cosim.errors import CosimError
from rcm_cosim.cosim.fmi import ADAPTIVE_METHODS, FIXED_METHODS, Integrator
from rcm_cosim.cosim.standalone import DEFAULT_SPAN, DEFAULT_STEPS, run_fmu
from rcm_cosim.exchange.ssp import run_ssp
from rcm_cosim.plants.build import build_fmus
from rcm_cosim.reporting import replay
from rcm_cosim.reporting.plots import result_figures
from rcm_cosim.reporting.sweep import write_sweep_report
from rcm_cosim.scenario.sweep import load_sweep, packaged_sweeps
from rcm_cosim.studies import table1
from rcm_cosim.studies.runner import run_report


def cmd_build_fmus(args: argparse.Namespace) -> int:
    """Build the plant FMUs (rcm_cosim.plants.build.FMU_NAMES) and print their paths."""
    versions = ("2.0", "3.0") if args.fmi_version == "all" else (args.fmi_version,)
    for version in versions:
        paths = build_fmus(out_dir=args.out_dir, force=args.force, fmi_version=version)
        for name, path in paths.items():
            print(f"{name}: {path}" if version == "2.0" else f"{name} (FMI 3.0): {path}")
    return EXIT_OK


def _overrides(args) -> dict:
    """Scenario overrides from ``--stop-time``, ``--controller`` and ``--set FIELD=VALUE``."""
    over = {}
    if args.stop_time is not None:
        over["run.stop_time"] = args.stop_time
    if args.controller is not None:
        over["controller.kind"] = args.controller
    for item in args.set or ():
        if "=" not in item:
            raise UsageError(f"--set expects FIELD=VALUE (TOML value), got {item!r}")
        key, value = item.split("=", 1)
        try:
            over[key.strip()] = tomllib.loads(f"v = {value}")["v"]
        except tomllib.TOMLDecodeError:
            over[key.strip()] = value  # a bare string
    return over


def _bar(args) -> bool:
    """A run's progress bar: not with --quiet, nor when stderr is not a terminal (a log file, a pipe)."""
    return not args.quiet and sys.stderr.isatty()


def _refuse(options: dict[str, bool], what: str) -> None:
    """A UsageError naming the options given (True) that do not apply to this kind of target."""
    given = [opt for opt, used in options.items() if used]
    if given:
        raise UsageError(f"{', '.join(given)}: only for {what}")


def cmd_run(args: argparse.Namespace) -> int:
    """Run a scenario's closed loop (signals.csv, summary.json, figures), an SSP, or one FMU."""
    target = str(args.scenario)
    if target.endswith(".fmu"):
        _refuse({"--controller": args.controller is not None, "--set": bool(args.set)}, "a scenario")
        return _run_fmu(args)
    _refuse({"--step": args.step is not None, "--model-exchange": args.model_exchange,
                   "--integrator": args.integrator is not None}, "an FMU (MODEL.fmu)")
    _refuse({"--replay": args.replay and target.endswith(".ssp")}, "a scenario run (summary.json)")
    if target.endswith(".ssp"):
        _refuse({"--controller": args.controller is not None, "--set": bool(args.set)}, "a scenario")
        return _run_ssp(args)
    check_out(args.out)
    s = scenario.load(args.scenario)
    over = _overrides(args)
    if over:
        s = scenario.replace(s, **over)
    with RunFolder(args.out):  # the scenario is valid: now the folder is emptied for this run
        try:
            result = closedloop.simulate(s, out_dir=args.out, progress=_bar(args))
        except CosimError as exc:  # a run that diverged says why (an unstable loop at its sample time)
            raise add_divergence_hint(exc, s) from None
        result_figures(result)
        page = replay.write_replay(args.out) if args.replay else None
    m = result.metrics
    print(f"{s.name} ({s.controller.kind}, disturbance {s.disturbance.kind}): "
          f"RMSE traj {m.rmse_traj_mm:.3f} mm, RMSE rcm {m.rmse_rcm_mm:.3f} mm, "
          f"max traj {m.max_traj_mm:.3f} mm, max rcm {m.max_rcm_mm:.3f} mm")
    print(f"results in {args.out}: signals.csv, summary.json, path.png, errors.png")
    if page is not None:
        print(f"replay: {page} ({page.stat().st_size / 1e6:.1f} MB; open it in a browser)")
    return EXIT_OK


def cmd_replay(args: argparse.Namespace) -> int:
    """Write replay.html of a finished run's folder: the run in 3D, animated, opening offline."""
    if not Path(args.dir).is_dir():
        raise UsageError(f"{args.dir}: no such run folder (a run's --out, with its signals.csv and summary.json)")
    with RunFolder(args.dir, command="rcm-cosim replay").held():  # not while a run writes the folder
        path = replay.write_replay(args.dir)
    print(f"replay: {path} ({path.stat().st_size / 1e6:.1f} MB; open it in a browser)")
    return EXIT_OK


def _run_ssp(args: argparse.Namespace) -> int:
    """`rcm-cosim run system.ssp`: the SSP's closed loop in our master."""
    with RunFolder(args.out):
        _, m = run_ssp(args.scenario, out_dir=args.out, stop_time=args.stop_time, progress=_bar(args))
    if m is not None:
        print(f"{args.scenario}: RMSE traj {m.rmse_traj_mm:.3f} mm, RMSE rcm {m.rmse_rcm_mm:.3f} mm, "
              f"max traj {m.max_traj_mm:.3f} mm, max rcm {m.max_rcm_mm:.3f} mm")
    print(f"results in {args.out}: signals.csv")
    return EXIT_OK


def _run_fmu(args: argparse.Namespace) -> int:
    """`rcm-cosim run MODEL.fmu`: one FMU through the master, every output into signals.csv."""
    integrator = None
    if args.model_exchange:
        try:
            integrator = Integrator(method=args.integrator) if args.integrator else Integrator()
        except ValueError as exc:
            raise UsageError(str(exc)) from None
    elif args.integrator is not None:
        raise UsageError("--integrator: only with --model-exchange")
    with RunFolder(args.out):
        rec = run_fmu(args.scenario, args.out, stop_time=args.stop_time, step=args.step, integrator=integrator,
                      progress=_bar(args))
    e = rec.meta["experiment"]
    print(f"{args.scenario}: t = {e['start']:g} .. {e['stop']:g} s, step {e['step']:g} s"
          + (f" ({e['source']})" if e["source"] else ""))
    term = rec.meta.get("terminated")
    if term:
        print(f"FMU '{term['component']}' asked to end the simulation at t = {term['time']!r} s; "
              f"last row at t = {term['last_row_time']!r} s")
    print(f"results in {args.out}: signals.csv ({len(rec)} rows, {len(rec.names)} outputs)")
    return EXIT_OK


def _check_table1_args(args) -> None:
    """The table1 options argparse cannot check, as one-line usage errors."""
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be >= 1, got {args.jobs}")
    for opt, value in (("--seeds", args.seeds), ("--extra-seeds", args.extra_seeds)):
        if value is not None and value < 1:
            raise UsageError(f"{opt} must be >= 1 (the realistic plant's noise and mismatch draws per case), "
                             f"got {value}")
    if args.mass_scale is not None and not (math.isfinite(args.mass_scale) and args.mass_scale >= 0):
        raise UsageError(f"--mass-scale must be a finite number >= 0 (relative std of the plant's mismatch), "
                         f"got {args.mass_scale:g}")
    if args.no_extras and args.extras is not None:
        raise UsageError("--no-extras and --extras: give one of them")
    if args.scheduler is not None and args.jobs is not None:
        raise UsageError("--jobs and --scheduler: give one of them (the scheduler's cluster has its own workers)")


def _table1_line(rows) -> str:
    """One case's line: its RMSEs on each plant (mean ± std on the realistic one) and the paper's."""
    def value(r, metric):
        if getattr(r, metric) is None:
            return f"{r.plant} failed"
        std = getattr(r, f"{metric}_std")
        return f"{r.plant} {getattr(r, metric):.3f}" + ("" if std is None else f" ± {std:.3f}")

    r0 = rows[0]
    return (f"{r0.experiment:>3} {r0.trajectory:<6} {r0.controller:<11} traj "
            + ", ".join(value(r, "rmse_traj_mm") for r in rows) + f" (paper {r0.paper_rmse_traj_mm:.2f})  rcm "
            + ", ".join(value(r, "rmse_rcm_mm") for r in rows) + f" (paper {r0.paper_rmse_rcm_mm:.2f}) mm")


def cmd_table1(args: argparse.Namespace) -> int:
    """Run the cases of the paper's Table 1 on both plants and write table1.md, table1.json and figures."""
    _check_table1_args(args)
    extras = False if args.no_extras else (True if args.extras is None else args.extras)
    with RunFolder(args.out), ProgressBar("table1", quiet=args.quiet, unit="run") as bar:
        table, _ = table1.run(args.out, stop_time=args.stop_time, jobs=2 if args.jobs is None else args.jobs,
                              extras=extras,
                              on_progress=bar, seeds=args.seeds, extra_seeds=args.extra_seeds,
                              mass_scale=args.mass_scale, plants=args.plants, keep_signals=args.keep_signals,
                              scheduler=args.scheduler)
    cases: dict = {}
    for r in table.rows:
        cases.setdefault((r.experiment, r.trajectory, r.controller), []).append(r)
    for rows in cases.values():
        print(_table1_line(rows))
    for plant in args.plants:
        vs = [v for v in table.verdicts if v.plant == plant]
        if vs:
            print(f"{plant}: {sum(v.holds for v in vs)} of {len(vs)} of the paper's comparisons hold"
                  + ("" if plant == "ideal" else " on the mean (seed by seed: "
                     + ", ".join(f"{v.holds_in_seeds}/{v.seeds}" for v in vs) + ")"))
    failed = [r for r in table.runs if r.error is not None]
    if failed:
        print(f"{len(failed)} of {len(table.runs)} runs ended in an error (a safety stop, a divergence): "
              "counted in their rows, listed in table1.md")
    changed = table.findings
    if changed:
        print(f"the realistic arm changes {len(changed)} of the verdicts (a finding; see table1.md)")
    print(f"see {args.out}/table1.md")
    return EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    """Run every run of a sweep file on Dask and write runs.parquet, runs.csv, sweep.md and figures."""
    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be >= 1, got {args.workers}")
    if args.workers is not None and args.scheduler is not None:
        raise UsageError("--workers and --scheduler: give one of them (the scheduler's cluster has its own workers)")
    if args.stop_time is not None and not (math.isfinite(args.stop_time) and args.stop_time > 0):
        raise UsageError(f"--stop-time must be a finite number > 0 (s), got {args.stop_time:g}")
    check_out(args.out)
    sweep = load_sweep(args.sweep, {} if args.stop_time is None else {"run.stop_time": args.stop_time})
    with RunFolder(args.out, keep=args.resume), ProgressBar("sweep", quiet=args.quiet, unit="run") as bar:
        outcome = run_sweep(sweep, args.out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                            keep_signals=args.keep_signals, on_progress=bar)
        report = write_sweep_report(sweep, outcome.rows, args.out)
    counts = ", ".join(f"{outcome.count(s)} {s}" for s in ("ok", "failed", "diverged"))
    again = f" ({outcome.resumed} finished before, skipped)" if outcome.resumed else ""
    print(f"{sweep.name}: {outcome.total} runs{again}: {counts}")
    print(f"results in {args.out}: runs.parquet, runs.csv, {report.name}, runs/NNNNN/summary.json")
    return EXIT_OK


def _add_sweep_parser(sub) -> None:
    p = sub.add_parser("sweep", **subparser_kwargs(
        "sweep", "run a parameter sweep or Monte Carlo study of a scenario on Dask (a laptop or a cluster)",
        "Run every run of a sweep file (a base scenario, fixed overrides, grid axes and random axes over any "
        "scenario field by its dotted name, samples per grid point, a seed) on Dask distributed: a local cluster of "
        "worker processes, or a running scheduler. Each run writes runs/NNNNN/summary.json; runs.parquet and "
        "runs.csv hold one row per run (swept values, metrics, status ok / failed / diverged, message, wall time, "
        "worker), rewritten as runs finish; sweep.md shows the metrics by grid point and against each random "
        "axis. A failing run is recorded and the sweep goes on; a killed worker's runs are retried; Ctrl-C keeps "
        "the finished runs and --resume runs the rest. Packaged sweeps: " + ", ".join(sorted(packaged_sweeps()))
        + "."))
    p.add_argument("sweep", metavar="SWEEP", help="a sweep file (.toml) or a packaged sweep's name")
    p.add_argument("--out", default="out/sweep", help="output folder (default: out/sweep)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="a running Dask scheduler (tcp://host:8786) instead of a local cluster; its workers must "
                        "see --out and have this package installed")
    p.add_argument("--resume", action="store_true",
                   help="keep --out's finished runs (their run.json) and run only the others (same sweep file)")
    p.add_argument("--stop-time", type=float, default=None,
                   help="override run.stop_time (s) of every run, for a quick look")
    p.add_argument("--keep-signals", action="store_true",
                   help="keep every run's signals.csv (default: only summary.json, to bound disk use)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (there is none when stderr is not a terminal)")
    p.set_defaults(func=cmd_sweep)


def cmd_report(args: argparse.Namespace) -> int:
    """Run the packaged studies (or a folder of your own) and write their reports and an index."""
    with RunFolder(args.out):
        index = run_report(args.out, args.studies, args.only, quiet=args.quiet)
    print(f"reports written; index: {index}")
    return EXIT_OK


def _add_run_parser(sub) -> None:
    p = sub.add_parser("run", **subparser_kwargs(
        "run", "run a scenario's closed loop, an SSP, or any FMU through the master",
        "Run a scenario's closed loop (the arm FMU, the organ FMU when disturbed, the controller block) and "
        "write signals.csv (every signal, units in the header), summary.json (errors in mm, the resolved "
        "configuration, versions), path.png and errors.png into --out; or run an SSP archive, or any FMU "
        "(FMI 2.0 or 3.0), through the same master."))
    p.add_argument("scenario", nargs="?", default="breathing", metavar="SCENARIO|SYSTEM.ssp|MODEL.fmu",
                   help="packaged scenario name, a .toml file, an SSP archive (.ssp), or an FMU (.fmu, FMI 2.0 "
                        "or 3.0: every output is written to signals.csv) (default: breathing, the flagship)")
    p.add_argument("--out", default="out/run", help="output folder (default: out/run)")
    p.add_argument("--stop-time", type=float, default=None,
                   help="override run.stop_time (s); for an FMU, default its default experiment's stop time "
                        f"(else start + {DEFAULT_SPAN:g} s)")
    p.add_argument("--step", type=float, default=None,
                   help="FMU only: communication step (s); default its default experiment's step size "
                        f"(else the span / {DEFAULT_STEPS})")
    p.add_argument("--model-exchange", action="store_true",
                   help="FMU only: use its Model Exchange interface, integrated between communication points")
    p.add_argument("--integrator", default=None, choices=FIXED_METHODS + ADAPTIVE_METHODS,
                   help=f"with --model-exchange: the integrator (default {Integrator().method})")
    p.add_argument("--controller", choices=("decoupled", "mpc", "mpc-fuzzy"), default=None,
                   help="override controller.kind")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override any scenario field (VALUE in TOML), e.g. --set controller.servo_feedforward=false "
                        "(repeatable)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (there is none when stderr is not a terminal)")
    p.add_argument("--replay", action="store_true", help="also write replay.html (see rcm-cosim replay)")
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("replay", **subparser_kwargs(
        "replay", "write replay.html of a finished run: arm, tool, trocar, tissue and tip "
        "paths in 3D, animated (play, pause, time slider), opening offline in a browser"))
    p.add_argument("dir", help="a run's --out folder (signals.csv and summary.json)")
    p.set_defaults(func=cmd_replay)


def _add_table1_parser(sub) -> None:
    p = sub.add_parser("table1", **subparser_kwargs(
        "table1", "reproduce the paper's Table 1 (eight cases, on the ideal and the realistic plant)",
        "Run the eight cases of the paper's Table 1 (experiment one: decoupled baseline against MPC; experiment "
        "two: MPC without and with the fuzzy compensator; zig-zag and sine paths) on the ideal plant (once: it "
        "is deterministic) and on the realistic arm (plant.profile = lwr4plus) over --seeds noise and mismatch "
        "draws, and by default the extra runs that show where the differences come from (among them the "
        "paper's own MPC cost, controller.mpc.feedforward = false); write table1.md, table1.json (measured "
        "beside the paper's values, mean and sample std over the seeds, the paper's claims checked on both "
        "plants) and figures. A progress bar counts the finished runs."))
    p.add_argument("--out", default="out/table1", help="output folder (default: out/table1)")
    p.add_argument("--stop-time", type=float, default=None, help="shorten every run (s), for a quick look")
    p.add_argument("--jobs", type=int, default=None,
                   help="parallel runs, at least 1: worker processes of a local Dask cluster, as rcm-cosim sweep's "
                        "--workers (1: one after the other, no cluster) (default 2)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="run on a running Dask scheduler's cluster (tcp://host:8786) instead, as rcm-cosim sweep does")
    p.add_argument("--seeds", type=int, default=DEFAULT_SEEDS, metavar="N",
                   help="runs of each case on the realistic plant, at least 1: seed i draws its sensor noise "
                        f"(plant.seed) and its model mismatch (plant.mismatch_seed) (default {DEFAULT_SEEDS})")
    p.add_argument("--extra-seeds", type=int, default=None, metavar="K",
                   help="seeds of the realistic plant for the extra runs (default: as --seeds)")
    p.add_argument("--mass-scale", type=float, default=None, metavar="S",
                   help="relative std of the plant's seeded mismatch of masses and friction (plant.mass_scale); "
                        "default the scenario's, or "
                        f"{DEFAULT_MASS_SCALE:g} where it is 0 (an assumption, see table1.md)")
    p.add_argument("--plants", nargs="+", choices=PLANTS, default=list(PLANTS),
                   help="the plants to run on (default both: ideal once per case, lwr4plus per seed)")
    p.add_argument("--extras", nargs="+", choices=EXTRAS, default=None, metavar="NAME",
                   help="only these extra runs, of: " + ", ".join(EXTRAS) + " (default all)")
    p.add_argument("--no-extras", action="store_true",
                   help="only the eight cases (none of the variants, the equal-gain or the pivot runs)")
    p.add_argument("--keep-signals", action="store_true",
                   help="keep every run's signals.csv (default: the ideal runs' and the eight cases' first seed's, "
                        "for the figures; the others' summary.json holds their metrics)")
    p.add_argument("--quiet", action="store_true", help="no progress bar (there is none when stderr is not a terminal)")
    p.set_defaults(func=cmd_table1)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand."""
    parser = argparse.ArgumentParser(
        prog="rcm-cosim", formatter_class=Formatter, epilog=EPILOG,
        description="Co-simulation of a KUKA LWR4+ arm holding a laparoscopic tool under a remote-centre-of-motion "
                    "constraint: closed-loop runs, the paper's Table 1, stability analysis, FMU and SSP exchange. "
                    "'rcm-cosim COMMAND --help' shows a command's options and examples.")
    parser.add_argument("--version", action="version", version=f"rcm-cosim {__version__}",
                        help="print the package version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True

    p = sub.add_parser("build-fmus", **subparser_kwargs(
        "build-fmus", "build the plant FMUs (LWR4plus.fmu, OrganMotion.fmu, AbdominalWall.fmu)",
        "Build the plant FMUs (LWR4plus.fmu: the arm with its joint servo and tool; OrganMotion.fmu: breathing "
        "organ, trocar motion, tissue contact; AbdominalWall.fmu: the abdominal wall and trocar seal on the "
        "tool) from their C sources, for FMI 2.0 and 3.0, and print their paths. "
        "Every command builds them on first use too; an FMU is rebuilt only when one of its inputs changed."))
    p.add_argument("--out-dir", default=None,
                   help="output folder (default: build/fmus in a checkout, else a user cache; $RCM_COSIM_FMU_DIR)")
    p.add_argument("--force", action="store_true", help="rebuild even when the FMUs are up to date")
    p.add_argument("--fmi-version", choices=("2.0", "3.0", "all"), default="all",
                   help="which FMI version(s) to build (default: all)")
    p.set_defaults(func=cmd_build_fmus)

    _add_run_parser(sub)

    _add_table1_parser(sub)

    _add_sweep_parser(sub)

    p = sub.add_parser("report", **subparser_kwargs(
        "report", "run the studies (Table 1, stability, robustness) and write reports/ (Markdown, HTML, figures)",
        "Run the packaged studies (Table 1; the stability analysis of experiment two in both planes with its "
        "cross-checks; the robustness sweep, on a local Dask cluster), or the study files of --studies, and write "
        "a report per study, an index and every "
        "packaged scenario's parameters, in Markdown and HTML. A progress bar per study shows its stages."))
    p.add_argument("--out", default="reports", help="output folder (default: reports)")
    p.add_argument("--studies", default=None, metavar="DIR",
                   help="a folder of your own study files instead of the packaged studies (table1, stability, "
                        "robustness)")
    p.add_argument("--only", nargs="+", default=None, help="run only these studies (file stems)")
    p.add_argument("--quiet", action="store_true", help="no progress bars (there are none when stderr is not a terminal)")
    p.set_defaults(func=cmd_report)

    add_analyse_parser(sub)
    add_exchange_parsers(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``rcm-cosim`` console script; returns the exit status (see the epilog)."""
    return run_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
