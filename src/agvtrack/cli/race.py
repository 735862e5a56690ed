"""``agvtrack race``: LM, Adam, CMA-ES, PPO and SAC training the same tracker on equal budgets."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Annotated

from agvtrack.cli._choices import RACE_INITIALISATIONS, RACE_OPTIMIZERS, RACE_POLICIES
from agvtrack.cli.app import app, command_line, friendly_errors, log_line, stdout
from agvtrack.cli.options import Force, OutFolder, count_option, option, quick_option

__all__ = ["race_command"]

OPTIMIZER_NAMES = RACE_OPTIMIZERS
INITIALISATION_NAMES = RACE_INITIALISATIONS
POLICY_NAMES = RACE_POLICIES


def _names(option_name: str, text: str, allowed: tuple[str, ...]) -> tuple[str, ...]:
    from agvtrack.errors import ConfigError

    names = tuple(part.strip() for part in text.split(","))
    if any(not n for n in names) or len(set(names)) != len(names):
        raise ConfigError(option_name, text, f"comma-separated distinct names among {allowed}")
    for name in names:
        if name not in allowed:
            raise ConfigError(option_name, name, f"names among {list(allowed)}")
    return names


@app.command("race")
@friendly_errors
def race_command(
    out: OutFolder = Path("runs/race"),
    quick: Annotated[
        bool,
        quick_option(
            "lm, cma and ppo, 3 seeds, the same vehicle-steps for each: 250k, or two of the "
            "policy's Jacobians if more (nn_preview: 588k), minutes"
        ),
    ] = False,
    optimizers: Annotated[
        str | None,
        option(
            f"Comma-separated optimisers among {', '.join(OPTIMIZER_NAMES)} "
            "(default: lm,adam,cma,ppo; quick: lm,cma,ppo)."
        ),
    ] = None,
    seeds: Annotated[
        int | None, count_option("Seeds per optimiser (default 5, quick 3).", 1, 1000)
    ] = None,
    budget: Annotated[
        int | None,
        count_option(
            "Simulated vehicle-steps per training run, every optimiser's (default 4e6; "
            "quick: see --quick).",
            10,
            10**12,
        ),
    ] = None,
    init: Annotated[
        str | None,
        option(
            "Starts: imitation, scratch or both comma-separated (default both; quick imitation)."
        ),
    ] = None,
    policy: Annotated[
        str | None,
        option(
            f"The policy class trained, one of {', '.join(POLICY_NAMES)} (default nn_tracker: "
            "the tracker's 8-8-2 network; nn_preview: the preview tracker's 29-12-2 network "
            "and integral gains, from its shipped stage-1 parameters)."
        ),
    ] = None,
    jobs: Annotated[
        int | None,
        count_option(
            "Processes for the training runs, 1 or 2 (default: 2 when a second core is free).",
            1,
            2,
        ),
    ] = None,
    force: Force = False,
) -> None:
    """Train the tracker's network by each optimiser on equal budgets; race.json and report.html."""
    from agvtrack.app.race import run_race_pipeline
    from agvtrack.experiments.race import RaceSettings

    if policy is not None and policy not in POLICY_NAMES:
        from agvtrack.errors import ConfigError

        raise ConfigError("--policy", policy, f"one of {list(POLICY_NAMES)}")
    if quick:  # the quick budget is the policy's (RaceSettings.quick)
        settings = RaceSettings.quick(policy or RaceSettings.policy)
    else:
        settings = RaceSettings() if policy is None else RaceSettings(policy=policy)
    if optimizers is not None:
        settings = replace(settings, optimizers=_names("--optimizers", optimizers, OPTIMIZER_NAMES))
    if init is not None:
        settings = replace(settings, initialisations=_names("--init", init, INITIALISATION_NAMES))
    if seeds is not None:
        settings = replace(settings, seeds=seeds)
    if budget is not None:
        settings = replace(settings, budget=budget)
    if jobs is None:
        from agvtrack.workers import second_core_free

        jobs = 2 if second_core_free() else 1
    wall = run_race_pipeline(
        settings,
        out,
        jobs=jobs,
        command=command_line(),
        force=force,
        log=log_line,
    )
    stdout.print(f"race: {out}/race.json, report: {out}/report.html ({wall:.0f} s)")
