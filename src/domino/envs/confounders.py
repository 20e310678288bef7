"""Confounder sets, named train/test splits and the seeded per-reset draw."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np

ConfounderSets = dict[str, tuple[float, ...]]


class ConfounderError(ValueError):
    """Bad confounder input (unknown split, unknown name, empty set)."""


@dataclass(frozen=True)
class ConfounderSpace:
    """The confounder names of an env family and its named splits (e.g. ``train``, ``test``)."""

    names: tuple[str, ...]
    splits: Mapping[str, ConfounderSets]

    def __post_init__(self) -> None:
        for split, sets in self.splits.items():
            if tuple(sets) != self.names:
                raise ConfounderError(f"split {split!r} must define exactly {self.names}, got {tuple(sets)}")

    def resolve(
        self,
        split: str = "train",
        confounders: Mapping[str, Sequence[float]] | None = None,
        fixed: Mapping[str, float] | None = None,
    ) -> ConfounderSets:
        """The sets to draw from: the split's, with ``confounders`` replacing and ``fixed`` pinning values."""
        if split not in self.splits:
            raise ConfounderError(f"unknown split {split!r}; valid splits: {', '.join(self.splits)}")
        sets = dict(self.splits[split])
        for source, overrides in (("confounders", confounders or {}), ("fixed", fixed or {})):
            for name, values in overrides.items():
                if name not in self.names:
                    raise ConfounderError(
                        f"unknown confounder {name!r} in {source}=; valid names: {', '.join(self.names)}"
                    )
                values = (values,) if source == "fixed" else values
                try:
                    values = tuple(float(v) for v in values)
                except (TypeError, ValueError) as exc:
                    raise ConfounderError(f"{source}[{name!r}] must be numbers, got {values!r}") from exc
                if not values:
                    raise ConfounderError(f"{source}[{name!r}] is an empty set; give at least one value")
                sets[name] = values
        return sets

    def settings(self, split: str = "test") -> list[dict[str, float]]:
        """Every combination of the split's values (the evaluation grid), in a fixed order."""
        grids = np.meshgrid(*[np.asarray(self.splits[split][n]) for n in self.names], indexing="ij")
        return [
            {n: float(g.flat[i]) for n, g in zip(self.names, grids)} for i in range(grids[0].size)
        ]


def draw(sets: ConfounderSets, rng: np.random.Generator) -> dict[str, float]:
    """One uniform draw of every confounder from its discrete set (in name order)."""
    return {name: float(values[rng.integers(len(values))]) for name, values in sets.items()}


def environment_key(values: Mapping[str, float]) -> str:
    """An id equal exactly when the confounder values are equal, e.g. ``mass=1.5,damping=0.85``."""
    return ",".join(f"{name}={float(v)!r}" for name, v in values.items())
