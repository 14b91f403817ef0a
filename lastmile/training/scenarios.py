"""Failure starts as evaluation scenarios, the analogues of HIL-SERL's S1 and S2.

- `s1`: the plug tip pressed in hard contact on the port face beside the mouth, 1-3 mm off the axis in
  a random direction (the arm placed 0.5 mm before the face, tared, then the command driven `press`
  past the mouth plane). The handoff believes the tip sits on the port axis: the estimate that led it
  there was off by the offset.
- `s2`: the plug held misoriented in the grasp, tilted 3-6 deg about a random axis through the tip,
  beyond the nominal grasp noise; the arm is placed by the grasp without the tilt and the in-hand
  estimate of the handoff does not know it.

`scenario_start(name, rng)` draws the `sim.env.StartOffset` of one episode; `Rollout.episode(...,
scenario=name)` starts from it (its own random stream, so nominal episodes are unchanged).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from insertkit.errors import InsertkitError
from insertkit.sim.env import StartOffset
from insertkit.transforms import make_T, so3_exp

SCENARIOS = ("s1", "s2")


class UnknownScenarioError(InsertkitError, ValueError):
    """A scenario name that is not one of `SCENARIOS`."""


@dataclass(frozen=True)
class ScenarioConfig:
    s1_offset: tuple[float, float] = (0.001, 0.003)  # m off the axis
    s1_standoff: float = 0.0005  # m before the face where the arm is placed and tared
    s1_press: float = 0.005  # m past the mouth plane the command is driven (about 4 N at 800 N/m)
    s2_tilt: tuple[float, float] = (np.deg2rad(3.0), np.deg2rad(6.0))  # rad


def scenario_start(
    name: str, rng: np.random.Generator, config: ScenarioConfig = ScenarioConfig()
) -> StartOffset:
    """The start of one episode of scenario `name`, drawn from `rng`."""
    if name == "s1":
        r = rng.uniform(*config.s1_offset)
        phi = rng.uniform(0.0, 2 * np.pi)
        return StartOffset(
            lateral=(r * np.cos(phi), r * np.sin(phi)), standoff=config.s1_standoff, press=config.s1_press
        )
    if name == "s2":
        tilt = rng.uniform(*config.s2_tilt)
        phi = rng.uniform(0.0, 2 * np.pi)
        axis = np.array([np.cos(phi), np.sin(phi), 0.0])  # perpendicular to the plug's axis (tip z)
        return StartOffset(grasp_offset=make_T(so3_exp(tilt * axis), np.zeros(3)))
    raise UnknownScenarioError(f"scenario {name!r} is not known; use one of {list(SCENARIOS)}")


def online_start(share: float, seed: int, episode: int) -> str | None:
    """The failure start ("s1", "s2") online episode `episode` of a run seeded `seed` begins from, or None
    for the nominal handoff: a `share` of them (`TrainConfig.failure_starts`), S1 or S2 alike, on a stream
    of their own (with share 0 nothing is drawn, so a run without failure starts is unchanged)."""
    if share <= 0.0:
        return None
    rng = np.random.default_rng([seed, episode, 17])
    if rng.random() >= share:
        return None
    return SCENARIOS[int(rng.integers(len(SCENARIOS)))]


__all__ = ["SCENARIOS", "ScenarioConfig", "UnknownScenarioError", "online_start", "scenario_start"]
