"""Named parameter sets for a whole exploration: ``paper`` (the original's values, for
reproduction) and ``default`` (ours; docs/BENCHMARKS.md shows how it compares)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

from gpatlas.atlas.planner import AtlasParams
from gpatlas.explore.loop import ExplorerParams, StopCriteria
from gpatlas.gp.shape import GPParams
from gpatlas.gp.surface import SurfaceParams
from gpatlas.sim.camera import CameraParams
from gpatlas.sim.probe import ProbeParams

__all__ = ["PRESETS", "Preset", "get_preset"]


@dataclass(frozen=True)
class Preset:
    """Every stage's parameters for one simulated exploration."""

    name: str
    gp: GPParams
    atlas: AtlasParams
    stop: StopCriteria
    explorer: ExplorerParams
    probe: ProbeParams
    camera: CameraParams
    surface: SurfaceParams
    #: Marching-cubes resolution of the per-touch history (0: no per-touch metrics).
    history_resolution: int = 40

    def with_(self, **changes) -> Preset:
        return replace(self, **changes)

    def to_dict(self) -> dict:
        return {"name": self.name, "gp": self.gp.to_dict(), "atlas": self.atlas.to_dict(),
                "stop": asdict(self.stop), "explorer": asdict(self.explorer),
                "probe": asdict(self.probe), "camera": asdict(self.camera),
                "surface": asdict(self.surface), "history_resolution": self.history_resolution}


def _paper() -> Preset:
    return Preset(
        name="paper",
        gp=GPParams.paper(),
        atlas=AtlasParams.paper(),
        # The original simulation lowered the target from 0.2 in steps of 0.1 (ALGORITHM.md §5).
        stop=StopCriteria(variance_target=0.1, schedule_start=0.2, schedule_step=0.1),
        explorer=ExplorerParams(),
        probe=ProbeParams.paper(),
        camera=CameraParams(),
        surface=SurfaceParams(),
    )


def _default() -> Preset:
    # Tuned on 8 objects × 2 seeds (docs/BENCHMARKS.md, "Tuning the default preset") and
    # evaluated on all 18 objects × 3 seeds.
    return Preset(
        name="default",
        # Noise per source as on the real robot ("10 mm visual, 5 mm tactile"), and a frame
        # 1.3× the first cloud's radius: a partial view under-estimates the object, and the
        # unseen side should not crowd the prior sphere.
        gp=GPParams(noise_camera=0.01, noise_touch=0.005, frame_scale_factor=1.3),
        # New trees where the predicted surface is uncovered: "converged" then holds for the
        # whole predicted surface, not only for the first tree's reach.
        atlas=AtlasParams.paper().with_(**{"limits.max_trees": 8}),
        # V_max = 0.1 as in the paper. (0.05 was chosen while a single exhausted tree still
        # counted as convergence; with new trees, 0.1 gives fewer touches and lower error than
        # the paper preset: docs/BENCHMARKS.md.) No schedule.
        stop=StopCriteria(variance_target=0.1),
        explorer=ExplorerParams(),
        probe=ProbeParams(),
        camera=CameraParams(),
        surface=SurfaceParams(),
    )


PRESETS = {"paper": _paper, "default": _default}


def get_preset(name: str) -> Preset:
    """The named preset; unknown names raise ``ValueError`` listing the valid ones."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise ValueError(f"unknown preset {name!r}; choose one of {', '.join(PRESETS)}") \
            from None
