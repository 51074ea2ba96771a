"""Scenarios: terrain sequences with transitions, from YAML (packaged under ``firmware_sim/scenarios``)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml


@dataclass(frozen=True, slots=True)
class Segment:
    """``duration_s`` of walking on ``terrain``."""

    terrain: str
    duration_s: float


DURATION_JITTER = (0.7, 1.3)
"""Range of the factor :meth:`Scenario.shuffled` draws (uniformly) for each segment's duration."""


@dataclass(frozen=True, slots=True)
class Scenario:
    """A named terrain sequence; signals blend over ``transition_s`` after each change.

    ``segments`` is ``repeat`` rounds of the same circuit (the YAML ``repeat``), one after another.
    """

    name: str
    segments: tuple[Segment, ...]
    transition_s: float = 1.0
    repeat: int = 1

    @property
    def duration_s(self) -> float:
        return sum(s.duration_s for s in self.segments)

    def shuffled(self, seed: int, jitter: tuple[float, float] = DURATION_JITTER) -> Scenario:
        """The same segments, each round's in a random order and each duration × U(``jitter``).

        Every round keeps all its segments, so every terrain of the scenario stays present in every
        round; the same ``seed`` always gives the same scenario. A ``repeat`` that does not divide the
        segments is treated as one round.
        """
        rng = np.random.default_rng([seed, 0x5CE])
        n = len(self.segments)
        rounds = self.repeat if self.repeat >= 1 and n % self.repeat == 0 else 1
        size = n // rounds
        segs: list[Segment] = []
        for r in range(rounds):
            block = self.segments[r * size : (r + 1) * size]
            order = rng.permutation(size)
            factors = rng.uniform(jitter[0], jitter[1], size=size)
            segs += [
                Segment(block[i].terrain, block[i].duration_s * float(f))
                for i, f in zip(order, factors, strict=True)
            ]
        return dataclasses.replace(self, segments=tuple(segs))


def scenario_from_mapping(data: Any, source: str) -> Scenario:
    """Validate a parsed scenario; errors name the source and the offending key."""
    if not isinstance(data, dict) or not isinstance(data.get("segments"), list) or not data["segments"]:
        raise ValueError(f"{source}: a scenario is a mapping with a non-empty 'segments' list")
    segs = []
    for i, seg in enumerate(data["segments"]):
        if not isinstance(seg, dict) or not isinstance(seg.get("terrain"), str):
            raise ValueError(f"{source}: segments[{i}] needs a 'terrain' name")
        dur = seg.get("duration_s")
        if not isinstance(dur, int | float) or isinstance(dur, bool) or dur <= 0:
            raise ValueError(f"{source}: segments[{i}].duration_s must be a positive number, got {dur!r}")
        segs.append(Segment(seg["terrain"], float(dur)))
    repeat = data.get("repeat", 1)
    if not isinstance(repeat, int) or repeat < 1:
        raise ValueError(f"{source}: repeat must be an integer >= 1, got {repeat!r}")
    trans = data.get("transition_s", 1.0)
    if not isinstance(trans, int | float) or trans < 0:
        raise ValueError(f"{source}: transition_s must be a number >= 0, got {trans!r}")
    return Scenario(str(data.get("name", source)), tuple(segs) * repeat, float(trans), repeat)


def load_scenario(name_or_path: str) -> Scenario:
    """A packaged scenario by name (``default``, ``paper``, …) or a YAML file by path."""
    path = Path(name_or_path)
    if path.suffix in (".yaml", ".yml") or path.exists():
        return scenario_from_mapping(yaml.safe_load(path.read_text(encoding="utf-8")), str(path))
    res = resources.files("firmware_sim.scenarios").joinpath(f"{name_or_path}.yaml")
    if not res.is_file():
        raise ValueError(
            f"no packaged scenario {name_or_path!r}; packaged: {', '.join(packaged_scenarios())}"
        )
    return scenario_from_mapping(yaml.safe_load(res.read_text(encoding="utf-8")), name_or_path)


def packaged_scenarios() -> list[str]:
    """Names of the packaged scenarios."""
    files = resources.files("firmware_sim.scenarios").iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".yaml"))
