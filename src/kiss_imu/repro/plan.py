"""The stage graph and evaluation order, as DVC itself derives them for `dvc repro`."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from kiss_imu.errors import ReproError


@dataclass
class Plan:
    order: list[str]                 # dvc repro's evaluation order (upstream first)
    upstream: dict[str, list[str]]   # stage -> the stages of the plan whose outputs it reads
    stages: dict[str, Any]           # stage -> dvc.stage.Stage


def load_plan(repo, targets: Sequence[str] = ()) -> Plan:
    """Stages the targets need (all of dvc.yaml when none), with dvc repro's own functions."""
    from dvc.dvcfile import PROJECT_FILE
    from dvc.exceptions import DvcException
    from dvc.repo.reproduce import collect_stages, get_active_graph, plan_repro

    wanted = list(targets) or [PROJECT_FILE]
    try:
        stages = collect_stages(repo, wanted)
        # Frozen stages are cut from their dependencies, as dvc repro does.
        graph = get_active_graph(repo.index.graph)
        steps = plan_repro(graph, stages)
    except DvcException as exc:
        raise ReproError(f"cannot plan the stages of {' '.join(wanted)}: {exc}") from exc
    for st in steps:
        if st.is_import:
            raise ReproError(f"{st.addressing} is an import stage; kiss-imu repro runs pipeline stages "
                             "only: update it with `dvc update` first")
    names = {st: st.addressing for st in steps}
    # DVC's graph points from a stage to the stages it depends on.
    upstream = {names[st]: [names[u] for u in graph.successors(st) if u in names] for st in steps}
    return Plan([names[st] for st in steps], upstream, {names[st]: st for st in steps})
