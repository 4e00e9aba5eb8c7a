"""`octo-sitl tune`: tune a gain set's factors with Optuna over campaign flights flown on
the campaign engines (local pool, Ray, Dask; octo_sitl/tune/)."""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

from octo_sitl.cli.common import EXIT_LINK, positive


def register(sub) -> None:
    p = sub.add_parser(
        "tune",
        help="tune a gain set with Optuna over campaign flights (TUNE.yaml)",
        description="Tune the kp/kv/ki factors of a gain set with Optuna: every trial flies "
                    "the same flights of a campaign SPEC on a local process pool, Ray or Dask "
                    "and is judged on their worst case or CVaR (TUNE.yaml; docs/tuning.md). "
                    "The study lives in --storage (default DIR/study.db): a rerun continues it "
                    "up to --trials. The best set goes into DIR/airframe.yaml, a copy of the "
                    "airframe. Exit 0 done; 2 bad input or storage; 3 cluster unreachable or "
                    "lost (the study resumes).",
    )
    p.add_argument("tune", nargs="?", metavar="TUNE.yaml",
                   help="what to tune (default: kp and kv of the paper's sets at 10 kHz)")
    p.add_argument("--trials", type=positive(int), required=True, metavar="N",
                   help="complete trials the study should hold (a rerun continues to N)")
    p.add_argument("--engine", choices=("local", "ray", "dask"), default="local",
                   help="where each trial's flights fly: local process pool (default), or a "
                        "Ray / Dask cluster (one for the whole study)")
    p.add_argument("--address", metavar="ADDR",
                   help="cluster to use (Ray: auto or the head's host:6379; Dask: "
                        "tcp://host:8786); default: start a local one")
    p.add_argument("--workers", type=positive(int), metavar="N",
                   help="worker processes for local engines (default: the cores available)")
    p.add_argument("--storage", metavar="URL",
                   help="Optuna storage, any SQLAlchemy URL (default: sqlite:///DIR/study.db)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.set_defaults(func=cmd_tune)


def _mkdir(out: Path) -> None:
    from octo_sitl.errors import ConfigError

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ConfigError(f"--out {out}: cannot create the folder: {e.strerror}") from None


def cmd_tune(args: argparse.Namespace) -> int:
    """`octo-sitl tune`."""
    from octo_sitl.campaign import engines
    from octo_sitl.campaign.engines import ClusterError

    prog = engines.PROG[0]
    engines.PROG[0] = "octo-sitl tune"  # the command a cluster call's deadline names
    try:
        return _tune(args)
    except ClusterError as e:
        # As `campaign`: one line, then out at once (a cluster client's exit hooks would wait
        # on the lost cluster); the study is consistent and a rerun continues it.
        sys.stderr.write(f"octo-sitl tune: error: {e}\n")
        sys.stderr.flush()
        sys.stdout.flush()
        os._exit(EXIT_LINK)
    finally:
        engines.PROG[0] = prog


def _tune(args: argparse.Namespace) -> int:
    from octo_sitl.campaign import engines
    from octo_sitl.errors import ConfigError
    from octo_sitl.tune import result
    from octo_sitl.tune.config import load_tune
    from octo_sitl.tune.storage import default_url, make_sampler, open_storage, open_study
    from octo_sitl.tune.study import Progress, check, chosen, resolve_base, run_study

    cfg = load_tune(args.tune)
    base = resolve_base(cfg)
    check(cfg, base)
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: not a folder")
    created = not out.exists()
    url = args.storage
    # The cluster first: one that cannot be reached is exit 3 with nothing written.
    pool = engines.open_engine(args.engine, args.workers or engines.default_workers(),
                               args.address)
    try:
        if url is None:
            _mkdir(out)
            url = default_url(out)
            storage = open_storage(url)
        else:
            storage = open_storage(url)
            _mkdir(out)
        sampler = make_sampler(cfg.sampler, cfg.seed, len(cfg.metrics), bool(cfg.constraints))
        study = open_study(storage, cfg.study, ["minimize"] * len(cfg.metrics), sampler)
    except BaseException:
        pool.close()
        if created and out.exists():
            shutil.rmtree(out)
        raise
    progress = Progress(args.trials)
    try:
        flown = run_study(study, cfg, base, pool, args.trials, progress)
    except engines.ClusterError:
        progress.close()
        raise  # no close: it would wait on the lost cluster
    except BaseException:
        progress.close()
        pool.close()
        raise
    progress.close()
    pool.close()
    best = chosen(study)
    first = study.trials[0]
    text = result.provenance(cfg, base, study.study_name, url, best, first.values)
    path = result.write_airframe(cfg, base, out, best, text)
    (out / "best.json").write_text(json.dumps(result.summary(study, cfg, best, first.values),
                                              indent=2) + "\n")
    plot = result.plot_pareto(study, cfg, out / "pareto.png")
    vals = ", ".join(f"{m} {v:.4g}" for m, v in zip(cfg.metrics, best.values, strict=True))
    was = ", ".join(f"{v:.4g}" for v in first.values)
    print(f"tune: study {study.study_name}: flew {flown} trials ({len(study.trials)} in the "
          f"study); best trial {best.number}: {vals} (base {cfg.base_gain_set}: {was}); "
          f"gain set {cfg.name} in {path}" + (f"; {plot}" if plot else ""))
    return 0
