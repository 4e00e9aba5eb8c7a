"""The study's Optuna storage: a SQLite file in DIR by default, or any SQLAlchemy URL
(`optuna-dashboard URL` opens it). An unreachable or malformed URL is one ConfigError."""

from __future__ import annotations

import logging
from pathlib import Path

from octo_sitl.errors import ConfigError

STUDY_DB = "study.db"


def default_url(out: Path) -> str:
    return f"sqlite:///{(out / STUDY_DB).resolve()}"


def open_storage(url: str):
    """An RDBStorage at `url`, connected (ConfigError when it cannot be)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    logging.getLogger("sqlalchemy").setLevel(logging.ERROR)
    try:
        storage = optuna.storages.RDBStorage(url, engine_kwargs=_engine_kwargs(url))
        storage.get_all_studies()
    except Exception as e:  # SQLAlchemy's and the drivers' errors have no common base
        first = " ".join(str(e).split())[:200] or type(e).__name__
        raise ConfigError(f"--storage {url}: cannot open the study storage: {first}") from None
    return storage


def _engine_kwargs(url: str) -> dict:
    if url.startswith("sqlite"):
        return {"connect_args": {"timeout": 30}}
    return {"pool_pre_ping": True, "connect_args": {"connect_timeout": 10}}


def open_study(storage, name: str, directions: list[str], sampler):
    """The study `name` in `storage`, created or continued (its directions must match)."""
    import optuna

    try:
        return optuna.create_study(storage=storage, study_name=name, directions=directions,
                                   sampler=sampler, load_if_exists=True)
    except ValueError as e:
        raise ConfigError(f"study {name!r}: {e}") from None


def fail_stale(study) -> None:
    """Mark the trials a killed run left RUNNING as failed (they are flown again as new)."""
    import optuna

    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        study._storage.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)


def complete_trials(study) -> int:
    import optuna

    return len(study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)))


def trial_constraints(trial) -> list[float]:
    """The trial's objective.constraints values (<= 0 feasible), set by study.run_study
    before the trial is told: Optuna < 5's constraints_func (Optuna 5 reads the values the
    study sets with Trial.set_constraint)."""
    return list(trial.user_attrs.get("constraints", []))


def make_sampler(kind: str, seed: int, directions: int, constrained: bool = False):
    """TPE, CMA-ES or NSGA-II, seeded; `constrained`: the sampler ranks feasible trials first
    (objective.constraints; TPE, NSGA-II)."""
    import optuna

    old = constrained and not hasattr(optuna.trial.Trial, "set_constraint")
    extra = {"constraints_func": trial_constraints} if old else {}
    if kind == "cmaes":
        try:
            import cmaes  # noqa: F401
        except ImportError:
            raise ConfigError("objective.sampler cmaes needs the cmaes package "
                              "(pip install cmaes)") from None
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    if kind == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, **extra)
    return optuna.samplers.TPESampler(seed=seed, n_startup_trials=5,
                                      multivariate=directions == 1, **extra)
