"""Command line of the toolkit.

    aeb-cosim paper [--controller smc|lqr|both] [--out DIR] [--ego-step S] [--sumo-step S] [--force]
    aeb-cosim run SCENARIO [--controller smc|lqr|ttc|none] [--set key=value ...] [--out DIR] [--force]
    aeb-cosim ncap [--controller smc|lqr|ttc|none|both] [--subset] [--out DIR] [--force]
    aeb-cosim batch CONFIG.toml [--n N] [--seed S] [--workers W] [--scheduler local|ADDRESS] [--out DIR]
                    [--traces none|collisions|all] [--chunk-size C] [--force]
    aeb-cosim batch DIR --replay ID [--controller smc|lqr|ttc|none]
    aeb-cosim report DIR

Controllers: "smc" and "lqr" are the paper's AEB with that slip controller; "ttc" (the common
TTC-staged AEB) and "none" (no AEB, a driver model) are the baselines (docs/baselines.md);
``both`` is smc and lqr.

``aeb-cosim paper`` runs both controllers and writes to ``results/paper``:
``DIR/summary.json``, ``DIR/trace_<controller>.parquet`` and ``DIR/figures/*.png``, and
prints a table. With no arguments, ``aeb-cosim`` prints its help.

Every command records its inputs in ``DIR/run.toml`` and writes each result file
atomically (:mod:`cosim.outputs`). A folder holding the results of other inputs is
refused unless ``--force`` (which removes only this tool's files); with the same inputs
``paper`` and ``run`` rewrite them and ``ncap`` resumes, running only the tests that
are not finished (a test that failed runs again). ``ncap`` saves each test as it ends
in ``DIR/ncap.parts/``; Ctrl-C exits with 130 and keeps them.

``batch`` runs the samples of a batch configuration on worker processes (or a Dask
cluster) into ``DIR/results.parquet/`` (default ``results/<config name>``), resumable
in the same way (see :mod:`cosim.batch`); ``--replay ID`` runs one sample again with
its traces.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # imported where a table is made: a batch worker (which imports this module) needs none
    import pandas as pd

from aeb.params import CONTROLLERS, EGO_STEP_MAX_S, EGO_STEP_MIN_S
from cosim import outputs
from cosim.outputs import OutputError


def _positive_seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a step in seconds, got {text!r}") from None
    if not (0.0 < value <= 1.0) or math.isnan(value):
        raise argparse.ArgumentTypeError(f"step must be in (0, 1] s, got {text}")
    return value


def _out_folder(text: str) -> Path:
    """``--out``: a folder path; an empty one is refused (it would be the working folder)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path: name the output folder (use . for the working folder)")
    return Path(text)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="aeb-cosim",
        description="Hierarchical AEB co-simulated with SUMO",
        epilog="Start with `aeb-cosim paper`: the paper's scenario with both slip "
        "controllers, results in results/paper. `aeb-cosim COMMAND --help` "
        "for a command's options.",
    )
    sub = p.add_subparsers(dest="command")
    _add_paper_command(sub)
    _add_run_command(sub)
    _add_ncap_command(sub)
    _add_batch_command(sub)
    _add_report_command(sub)
    return p


def _add_paper_command(sub) -> None:
    """The ``paper`` command's arguments."""
    paper = sub.add_parser("paper", help="run the paper's scenario (section 3) headless")
    paper.add_argument(
        "--controller",
        choices=CONTROLLERS + ("both",),
        default="both",
        help="the paper's AEB with SMC or LQR slip control, or a baseline (ttc, none); both = smc and lqr (default)",
    )
    paper.add_argument(
        "--out", type=_out_folder, default=Path("results/paper"), help="output folder (default: results/paper)"
    )
    paper.add_argument(
        "--ego-step",
        type=_positive_seconds,
        default=1e-3,
        help=f"ego control/integration step in s, {EGO_STEP_MIN_S:g} to {EGO_STEP_MAX_S:g} (the range in "
        "which the integrator is shown accurate; default 0.001)",
    )
    paper.add_argument(
        "--sumo-step",
        type=_positive_seconds,
        default=0.01,
        help="SUMO step in s, a whole multiple of the ego step (default 0.01)",
    )
    paper.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    paper.add_argument("--force", action="store_true", help=FORCE_HELP)


def _add_run_command(sub) -> None:
    """The ``run`` command's arguments."""
    run = sub.add_parser("run", help="run one scenario (a TOML file, or a preset name: see cosim/scenarios/)")
    run.add_argument("scenario", help="path to a .toml file, or a preset: paper, ccrs, ccrm, ccrb, traffic")
    run.add_argument(
        "--controller",
        choices=CONTROLLERS,
        default=None,
        help="override the scenario's controller (ttc, none: the baselines)",
    )
    run.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a scenario field, e.g. --set ego_speed_kmh=60 or --set traffic.warmup_s=30",
    )
    run.add_argument(
        "--out", type=_out_folder, default=None, help="output folder (default: results/runs/<scenario name>)"
    )
    run.add_argument("--force", action="store_true", help=FORCE_HELP)


def _add_ncap_command(sub) -> None:
    """The ``ncap`` command's arguments."""
    ncap = sub.add_parser("ncap", help="run the Euro NCAP CCRs/CCRm/CCRb grid")
    ncap.add_argument(
        "--controller",
        choices=CONTROLLERS + ("both",),
        default="both",
        help="the controller (ttc, none: the baselines); both: smc and lqr (default)",
    )
    ncap.add_argument(
        "--out", type=_out_folder, default=Path("results/ncap"), help="output folder (default: results/ncap)"
    )
    ncap.add_argument("--subset", action="store_true", help="only a small representative subset of the grid")
    ncap.add_argument(
        "--force", action="store_true", help=FORCE_HELP + "; without it, the same command continues an interrupted grid"
    )


def _add_batch_command(sub) -> None:
    """The ``batch`` command's arguments."""
    batch = sub.add_parser(
        "batch",
        help="run a sampled batch of scenarios on worker processes or a Dask cluster",
        description="Run the samples of a batch configuration (or, with --replay, one sample "
        "of a finished batch folder again, with its traces).",
    )
    batch.add_argument(
        "config", metavar="CONFIG.toml|DIR", help="the batch configuration; with --replay, the batch's output folder"
    )
    batch.add_argument(
        "--n", type=_whole(1), default=None, metavar="N", help="number of samples (overrides the config's n)"
    )
    batch.add_argument(
        "--seed", type=_whole(0), default=None, metavar="S", help="sampling seed (overrides the config's seed)"
    )
    batch.add_argument(
        "--workers",
        type=_whole(1),
        default=None,
        metavar="W",
        help="worker processes, or the LocalCluster's with --scheduler local (default: one per core, "
        "here %d); with --scheduler ADDRESS it only sizes the chunks" % (os.cpu_count() or 1),
    )
    batch.add_argument(
        "--scheduler",
        default=None,
        metavar="local|ADDRESS",
        help="run on Dask: 'local' starts a LocalCluster of --workers processes, tcp://HOST:PORT "
        "connects to a running scheduler (default: local worker processes, no Dask)",
    )
    batch.add_argument(
        "--out", type=_out_folder, default=None, metavar="DIR", help="output folder (default: results/<config name>)"
    )
    batch.add_argument(
        "--traces",
        choices=("none", "collisions", "all"),
        default="none",
        help="keep the traces of no run, of runs with a collision, or of all, in DIR/traces (default: none)",
    )
    batch.add_argument(
        "--chunk-size",
        type=_whole(1),
        default=None,
        metavar="C",
        help="samples per chunk handed to a worker, all chunks that size (default: guided, chunks "
        "of up to min(500, samples / (4 workers)) that shrink towards the end, each at most "
        "1/(2 workers) of the samples left and at least 32, so the workers finish together)",
    )
    batch.add_argument(
        "--force",
        action="store_true",
        help=FORCE_HELP + "; without it, the same command continues an interrupted batch",
    )
    batch.add_argument(
        "--replay",
        type=_whole(0),
        default=None,
        metavar="ID",
        help="run sample ID of the batch in folder DIR again, writing DIR/replay/ID/",
    )
    batch.add_argument(
        "--controller",
        choices=CONTROLLERS,
        default=None,
        help="with --replay: only this controller (default: the batch's controllers)",
    )


def _add_report_command(sub) -> None:
    """The ``report`` command's arguments."""
    report = sub.add_parser(
        "report",
        help="turn a batch, ncap, paper or run folder into DIR/report.html",
        description="Write DIR/report.html: the folder's tables and figures in one "
        "self-contained page (readable offline), and print its path.",
    )
    report.add_argument(
        "folder", type=Path, metavar="DIR", help="an output folder of aeb-cosim batch, ncap, paper or run"
    )


def _whole(lowest: int):
    """An argparse type: a whole number >= ``lowest``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {lowest}, got {text!r}") from None
        if value < lowest:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {lowest}, got {text}")
        return value

    return parse


#: Help text of ``--force`` (all three commands).
FORCE_HELP = (
    "replace the results of a different run in the output folder (removes only the files this tool writes there)"
)


def run_paper_command(args: argparse.Namespace) -> int:
    from analysis.figures import RunLabel, paper_figures
    from cosim.paper import PaperScenario, run_paper
    from cosim.scenario import scenario_to_dict

    try:
        scenario = PaperScenario(ego_step_s=args.ego_step, sumo_step_s=args.sumo_step)
    except ValueError as exc:
        print(f"aeb-cosim paper: {exc}", file=sys.stderr)
        return 2
    controllers = ["smc", "lqr"] if args.controller == "both" else [args.controller]
    out: Path = args.out
    manifest = outputs.make_manifest(
        "paper",
        _argv(args),
        {"controllers": controllers, "scenarios": {c: scenario_to_dict(scenario.scenario(c)) for c in controllers}},
    )
    outputs.claim_out_dir(out, manifest, args.force)
    summaries = []
    try:
        for c in controllers:
            run = run_paper(c, scenario)
            outputs.write_parquet(out / f"trace_{c}.parquet", run.trace)
            if not args.no_figures:
                label = RunLabel(
                    "paper",
                    scenario.ego_step_s,
                    scenario.sumo_step_s,
                    f"mu = {scenario.mu:g}, margin {scenario.margin_m:g} m",
                )
                outputs.write_figures(
                    out / "figures",
                    lambda tmp, run=run, c=c, label=label: paper_figures(
                        run.trace, c, tmp, run.summary["t_release_s"], run.summary["t_reengage_s"], label
                    ),
                )
            summaries.append(run.summary)
            outputs.write_json(out / "summary.json", summaries)  # after each controller: a finished one is kept
    except KeyboardInterrupt:
        return _interrupted(
            "paper", f"{len(summaries)} of {len(controllers)} controller(s) finished, their results are in {out}/"
        )
    outputs.finish_manifest(out, manifest)
    print(results_table(summaries).to_string())
    print(f"\nego step {scenario.ego_step_s} s, SUMO step {scenario.sumo_step_s} s; results in {out}/")
    return 0


def results_table(summaries: list[dict]) -> pd.DataFrame:
    """Our figures beside the paper's, one column per (controller, source)."""
    from cosim.paper import PAPER_REPORTS

    keys = [
        "collision",
        "min_gap_m",
        "final_gap_m",
        "t_release_s",
        "t_reengage_s",
        "t_stop_s",
        "stopping_distance_m",
        "slip_error_pct_front",
        "slip_error_pct_rear",
        "wall_time_s",
    ]
    cols = {}
    for s in summaries:
        c = s["controller"]
        cols[(c, "ours")] = [s[k] for k in keys]
        cols[(c, "paper")] = [PAPER_REPORTS.get(c, {}).get(k, "") for k in keys]  # the baselines: not in the paper
    import pandas as pd

    df = pd.DataFrame(cols, index=keys)
    return df.map(lambda v: f"{v:.3f}" if isinstance(v, float) and not isinstance(v, bool) else v)


def run_command(args: argparse.Namespace) -> int:
    from cosim.run import check_log_fits, run_scenario
    from cosim.scenario import ScenarioError, load_scenario

    try:
        scenario = load_scenario(args.scenario, args.overrides)
        check_log_fits(scenario)  # before anything is written
    except ScenarioError as exc:
        print(f"aeb-cosim run: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out or Path("results") / "runs" / scenario.name
    manifest = outputs.make_manifest("run", _argv(args), _run_inputs(scenario, args.controller))
    outputs.claim_out_dir(out, manifest, args.force)
    try:
        result = run_scenario(scenario, args.controller, progress=True)
    except KeyboardInterrupt:
        return _interrupted("run", f"before the run finished; nothing new was written to {out}/")
    outputs.write_parquet(out / "trace.parquet", result.trace)
    outputs.write_json(out / "summary.json", result.outcome)
    outputs.finish_manifest(out, manifest)
    width = max(len(k) for k in result.outcome)
    for k, v in result.outcome.items():
        print(f"{k:<{width}}  {v:.3f}" if isinstance(v, float) else f"{k:<{width}}  {v}")
    print(f"\nresults in {out}/")
    return 0


def _argv(args: argparse.Namespace) -> list[str]:
    """The command line as typed (recorded in run.toml)."""
    return list(getattr(args, "argv", None) or ["aeb-cosim", *sys.argv[1:]])


def _interrupted(command: str, detail: str) -> int:
    """Ctrl-C: one line on stderr saying what is kept where; exit status 130 (128 + SIGINT)."""
    print(f"aeb-cosim {command}: interrupted; {detail}", file=sys.stderr)
    return 130


def _run_inputs(scenario, controller: str | None) -> dict:
    """The inputs ``aeb-cosim run`` records: the resolved scenario (controller override applied)
    and the SHA-256 of a lead CSV trace, whose contents the scenario only names."""
    import dataclasses
    import hashlib

    from cosim.scenario import scenario_to_dict

    resolved = scenario if controller is None else dataclasses.replace(scenario, controller=controller)
    inputs: dict = {"scenario": scenario_to_dict(resolved)}
    if resolved.lead is not None and resolved.lead.csv:
        csv = Path(resolved.lead.csv)
        inputs["files"] = {"lead_csv": {"path": str(csv), "sha256": hashlib.sha256(csv.read_bytes()).hexdigest()}}
    return inputs


def _ncap_inputs(controllers: list[str], tests) -> dict:
    """The inputs ``aeb-cosim ncap`` records: controllers, each test's fields, and the
    resolved preset scenario of each family (what a test changes of it are its fields)."""
    from cosim.ncap import FAMILIES
    from cosim.scenario import load_scenario, scenario_to_dict

    fields = ("test_id", "family", "ego_speed_kmh", "target_speed_kmh", "target_decel_mps2", "headway_m")
    families = [f for f in FAMILIES if any(t.family == f for t in tests)]
    return {
        "controllers": list(controllers),
        "tests": [{k: getattr(t, k) for k in fields} for t in tests],
        "presets": {f.lower(): scenario_to_dict(load_scenario(f.lower())) for f in families},
    }


def ncap_command(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from analysis.ncap_score import ncap_score, score_cells
    from cosim.ncap import ncap_grid, ncap_subset
    from cosim.run import run_ncap_test

    controllers = ["smc", "lqr"] if args.controller == "both" else [args.controller]
    tests = ncap_subset() if args.subset else ncap_grid()
    out: Path = args.out
    manifest = outputs.make_manifest("ncap", _argv(args), _ncap_inputs(controllers, tests))
    same = outputs.claim_out_dir(out, manifest, args.force)
    store = outputs.ChunkStore(out / outputs.PARTS_DIR)
    keys = [(c, t.test_id) for c in controllers for t in tests]
    rows = store.finished(keys) if same else {}  # a test that failed (an error row) runs again
    if rows:
        print(
            f"resuming: {len(rows)} of {len(keys)} tests done in {store.folder}/, "
            f"running the other {len(keys) - len(rows)}",
            flush=True,
        )
    try:
        terminal = sys.stderr.isatty()  # a bar on a terminal, plain lines in a log (as batch does)
        for c in controllers:
            todo = [t for t in tests if (c, t.test_id) not in rows]
            with tqdm(
                total=len(tests), initial=len(tests) - len(todo), desc=f"NCAP {c}", unit="test", disable=not terminal
            ) as bar:
                for test in todo:
                    row = run_ncap_test(test, c)  # a failing test is a row with its error, not a crash
                    store.save(row)  # on disk as soon as it ends
                    rows[(c, test.test_id)] = row
                    bar.update()
                    if not terminal:
                        done_c = sum((c, t.test_id) in rows for t in tests)
                        print(
                            f"NCAP {c}: {done_c}/{len(tests)} tests ({test.test_id} done)", file=sys.stderr, flush=True
                        )
    except KeyboardInterrupt:
        saved = sum(store.path(*k).is_file() for k in keys)  # counted on disk: what a resume will find
        return _interrupted(
            "ncap",
            f"{saved} of {len(keys)} tests finished, kept in {store.folder}/; run the same command again to continue",
        )
    import pandas as pd

    df = pd.DataFrame([rows[k] for k in keys])
    # Euro NCAP 2026 colour and points per test (analysis.ncap_score); "score" stays the simplified bands
    # (a table in which every test failed has no outcome columns; those rows score as failed)
    scoring = df.assign(**{c: math.nan for c in ("impact_relative_speed_kmh",) if c not in df})
    cells = score_cells(scoring)
    df["colour"], df["points"] = cells["colour"], cells["points"]
    outputs.write_parquet(out / "ncap.parquet", df)
    outputs.finish_manifest(out, manifest)
    show = [
        "controller",
        "test_id",
        "ego_speed_kmh",
        "target_speed_kmh",
        "collision",
        "impact_speed_kmh",
        "impact_relative_speed_kmh",
        "colour",
        "points",
    ]
    print(df[[c for c in show if c in df]].to_string(index=False))
    for c in controllers:
        scored = ncap_score(scoring[scoring["controller"] == c])
        gate = {
            True: "passed",
            False: "FAILED (a CCRs test <= 20 km/h not green: frontal score 0)",
            None: "not tested (no CCRs test <= 20 km/h)",
        }[scored.attrs["gate_passed"]]
        print(f"\nEuro NCAP 2026 car-to-car rear score, {c} (points; low-speed gate {gate}):")
        print(
            scored[
                ["cells", "failed", "green", "yellow", "orange", "brown", "red", "points_available", "score"]
            ].to_string(float_format=lambda v: f"{v:.3f}")
        )
        subset = (
            f" (--subset: {len(tests)} of the grid's {len(ncap_grid())} tests, not a rating)" if args.subset else ""
        )
        print(
            f"total: {scored.loc['total', 'score']:.3f} of {scored.loc['total', 'points_available']:g} points"
            + ("" if scored.attrs["complete"] else " (incomplete: a test failed to run)")
            + subset
        )
    failed = df["error"].astype(bool).sum() if "error" in df else 0
    if failed:
        print(f"\n{failed} test(s) failed to run; see the 'error' column of ncap.parquet", file=sys.stderr)
    print(f"\nresults in {out}/ncap.parquet")
    return 1 if failed else 0


def batch_command(args: argparse.Namespace) -> int:
    from cosim import batch
    from cosim.scenario import ScenarioError

    if args.replay is not None:
        return _batch_replay(args)
    if args.controller is not None:
        print(
            "aeb-cosim batch: --controller goes with --replay (a batch runs the config's controllers)", file=sys.stderr
        )
        return 2
    if args.scheduler is not None and not (
        args.scheduler == "local" or "://" in args.scheduler or ":" in args.scheduler
    ):
        print(
            f"aeb-cosim batch: --scheduler {args.scheduler!r}: expected 'local' or a scheduler address "
            "such as tcp://HOST:8786",
            file=sys.stderr,
        )
        return 2
    path = Path(args.config)
    if path.is_dir():
        print(
            f"aeb-cosim batch: {path} is a folder; give a batch configuration (.toml), or --replay ID "
            "to replay a sample of the batch in it",
            file=sys.stderr,
        )
        return 2
    try:
        api = batch.config_api()
    except ImportError as exc:
        print(f"aeb-cosim batch: batch configurations are not available in this installation ({exc})", file=sys.stderr)
        return 2
    try:
        config = api.load_batch_config(path, n=args.n, seed=args.seed)
    except ScenarioError as exc:  # BatchConfigError too: one line naming the field, nothing written
        print(f"aeb-cosim batch: {exc}", file=sys.stderr)
        return 2
    out: Path = args.out or Path("results") / config.name
    from cosim.batch import accelerate

    try:
        spec = accelerate.load_accelerate(path, config)
    except ScenarioError as exc:
        print(f"aeb-cosim batch: {exc}", file=sys.stderr)
        return 2
    run = {
        "force": args.force,
        "workers": args.workers,
        "scheduler": args.scheduler,
        "chunk_size": args.chunk_size,
        "traces": args.traces,
        "argv": _argv(args),
        "factory": api.batch_config_from_dict,
    }
    try:
        if spec is not None:  # pilot rounds, then the final round until the estimate is precise enough
            result = accelerate.run_accelerated(config, spec, out, **run)
        else:
            summary = batch.run_batch(config, out, **run)
    except batch.BatchInterrupted as exc:
        print(f"aeb-cosim batch: {exc}", file=sys.stderr)
        return 130
    except batch.BatchError as exc:
        print(f"aeb-cosim batch: {exc}", file=sys.stderr)
        return exc.exit_code
    if spec is not None:
        for line in accelerate.summary_lines(result):
            print(line)
        print(f"\nfinal rows in {out / accelerate.FINAL_NAME}; the estimate in {out / accelerate.ESTIMATE_NAME}")
        return 0
    for line in batch.summary_lines(summary):
        print(line)
    print(
        f"\nresults in {out / batch.RESULTS_DIR}/ (pandas.read_parquet reads the folder); log in {out / batch.LOG_NAME}"
    )
    failed = int((summary.table["status"] != "ok").sum())
    if failed:
        print(
            f"{failed} row(s) failed to run; see the 'error' column (the same command runs them again)", file=sys.stderr
        )
    return 1 if failed else 0


def _batch_replay(args: argparse.Namespace) -> int:
    from cosim import batch

    folder = Path(args.config)
    if not folder.is_dir():
        print(
            f"aeb-cosim batch: --replay needs the batch's output folder, and {folder} is not a folder", file=sys.stderr
        )
        return 2
    try:
        done = batch.replay(folder, args.replay, args.controller)
    except ImportError as exc:
        print(f"aeb-cosim batch: batch configurations are not available in this installation ({exc})", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return _interrupted(
            "batch",
            f"the replay did not finish; files written so far are in {folder / batch.REPLAY_DIR / str(args.replay)}/",
        )
    values = ", ".join(f"{k} = {v}" for k, v in done["values"].items())
    print(f"sample {args.replay}: {values}")
    keys = ["collision", "impact_speed_kmh", "min_gap_m", "final_gap_m", "min_ttc_s", "end_reason", "sim_time_s"]
    for rec in done["outcomes"]:
        shown = ", ".join(
            f"{k} {rec[k]:.3f}" if isinstance(rec[k], float) else f"{k} {rec[k]}" for k in keys if k in rec
        )
        print(f"  {rec['controller']}: {shown}")
    for c, p in done["traces"].items():
        print(f"trace {c}: {p}")
    print(f"summary: {done['summary']}")
    print(
        f"scenario: {done['scenario']}  (reproduce: aeb-cosim run {done['scenario']}"
        + (" --controller C)" if len(done["controllers"]) > 1 else ")")
    )
    return 0


def report_command(args: argparse.Namespace) -> int:
    from cosim.report import ReportError, build_report

    try:
        path = build_report(args.folder)
    except ReportError as exc:
        print(f"aeb-cosim report: {exc}", file=sys.stderr)
        return 2
    print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    typed = ["aeb-cosim", *argv]
    if not argv:  # nothing asked: the help, not a run that writes results
        _parser().print_help()
        return 0
    if argv[0].startswith("-") and argv[0] not in ("-h", "--help"):
        _parser().print_usage(sys.stderr)
        print(f"aeb-cosim: {argv[0]} needs a command first, e.g. `aeb-cosim paper {' '.join(argv)}`", file=sys.stderr)
        return 2
    args = _parser().parse_args(argv)
    args.argv = typed
    commands = {
        "paper": run_paper_command,
        "run": run_command,
        "ncap": ncap_command,
        "batch": batch_command,
        "report": report_command,
    }
    if args.command not in commands:
        _parser().print_help()
        return 2
    if args.command in ("paper", "run", "ncap", "batch"):
        from cosim.run import announce_kernel_compile

        announce_kernel_compile()
    try:
        return commands[args.command](args)
    except OutputError as exc:  # a bad or stale --out, a full disk: one line, no traceback
        print(f"aeb-cosim {args.command}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return _interrupted(args.command, "every file already written is complete (each is replaced atomically)")


if __name__ == "__main__":
    sys.exit(main())
