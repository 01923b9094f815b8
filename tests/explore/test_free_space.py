"""Evidence from every touch: the probe's travelled path is free space. An open bowl seen from
the side gets a phantom lid over its mouth (a smooth GPIS closes it); one poke down through the
mouth, which meets the bowl's floor, must remove it."""

from __future__ import annotations

import numpy as np

from gpatlas.actions import Poke
from gpatlas.explore.loop import Explorer, ExplorerParams, StopCriteria
from gpatlas.explore.strategies import Proposal
from gpatlas.gp.shape import GPParams
from gpatlas.sim.camera import DepthCamera
from gpatlas.sim.objects import make_object
from gpatlas.sim.probe import ProbeParams, RayProbe

Z95 = 1.959963984540054


class _PokeDown:
    """A scripted strategy: one poke straight down through ``target``, then nothing."""

    name = "poke-down"

    def __init__(self, target):
        self.target = np.asarray(target, dtype=float)
        self.done = False

    def propose(self, model, rng, goal):
        if self.done:
            return Proposal(None, True, float("nan"), status="converged")
        self.done = True
        return Proposal(Poke(self.target, [0.0, 0.0, -1.0]), False, float("nan"))


def _lid(model, x, y, z_floor, z_rim, z=Z95) -> np.ndarray:
    """Points of the vertical line through the mouth, between floor and rim, where the model
    allows the surface (mu <= z sigma: |mu| <= 1.96 sigma, or the inside, mu < 0)."""
    heights = np.linspace(z_floor + 0.01, z_rim, 60)
    line = np.column_stack([np.full_like(heights, x), np.full_like(heights, y), heights])
    f, v = model.value_and_variance(line)
    return heights[f <= z * np.sqrt(v)]


def _explore(use_free_space: bool, label: str = "clearance"):
    bowl = make_object("bowl")
    lo, hi = bowl.bounds
    centre = (lo + hi) / 2
    # a low side view: the inside of the bowl is hidden, the mouth looks closed
    eye = centre + np.array([0.5, 0.0, 0.12])
    cloud = DepthCamera().capture(bowl, np.random.default_rng(0), eye=eye, target=centre)
    floor = RayProbe(bowl, ProbeParams()).execute(Poke([centre[0], centre[1], hi[2]],
                                                       [0, 0, -1])).contacts[0, 2]
    explorer = Explorer(_PokeDown([centre[0], centre[1], hi[2] - 0.005]),
                        gp_params=GPParams(free_space_label=label),
                        stop=StopCriteria(max_touches=1),
                        params=ExplorerParams(use_free_space=use_free_space)).start(cloud)
    before = _lid(explorer.model_, centre[0], centre[1], floor, hi[2])
    record = explorer.run(RayProbe(bowl, ProbeParams())).records[0]
    after = _lid(explorer.model_, centre[0], centre[1], floor, hi[2])
    inside_after = _lid(explorer.model_, centre[0], centre[1], floor, hi[2], z=0.0)
    return before, after, record, floor, inside_after


def test_a_poke_through_the_phantom_lid_removes_it():
    before, after, record, floor, _ = _explore(use_free_space=True)
    assert before.size > 10  # the phantom lid: the model allows a surface over the mouth
    assert record.observation.n_contacts == 1
    assert abs(record.observation.contacts[0, 2] - floor) < 1e-6  # the probe met the floor
    assert after.size <= 0.2 * before.size


def test_without_free_space_the_lid_stays():
    before, after, _, _, inside_after = _explore(use_free_space=False)
    assert before.size > 10 and after.size > 0.5 * before.size and inside_after.size > 0


def test_as_an_inequality_one_poke_removes_the_lid_too():
    """Free space as f > 0 (GPParams.free_space_label="inequality"): after the pass the
    model puts no point of the line inside, and the band over the mouth is at most half what
    it was (assumed-density filtering leaves some uncertainty where the clearance labels
    leave none: they claim a distance the probe did not measure)."""
    before, after, record, floor, inside_after = _explore(use_free_space=True,
                                                          label="inequality")
    assert abs(record.observation.contacts[0, 2] - floor) < 1e-6
    assert before.size > 10 and after.size <= 0.5 * before.size and inside_after.size == 0
