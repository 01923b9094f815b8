"""Parameters of the reports (one frozen, validated dataclass for the whole stage)."""

from __future__ import annotations

from dataclasses import dataclass

from gpatlas._validate import integer_at_least

__all__ = ["ReportParams"]


def _fraction(value, name: str) -> None:
    if not 0.0 <= float(value) <= 1.0:
        raise ValueError(f"ReportParams.{name} must be in [0, 1], got {value!r}")


def _colorscale(name) -> None:
    import matplotlib
    from plotly.colors import named_colorscales

    if not isinstance(name, str) or name.lower() not in named_colorscales() \
            or name.lower() not in matplotlib.colormaps:
        raise ValueError(f"ReportParams.colorscale must name a colour scale known to plotly and "
                         f"matplotlib (e.g. 'Viridis'), got {name!r}")


@dataclass(frozen=True)
class ReportParams:
    """How run and campaign reports are drawn and how much data they embed.

    Parameters
    ----------
    coordinate_decimals : int
        Coordinates embedded in the HTML are rounded to this many decimals of a metre
        (4: 0.1 mm) and stored as float32.
    max_frames : int
        At most this many slider steps (surfaces after touch k); longer runs keep evenly spaced
        touches, always the first (k = 0) and the last.
    max_cloud_points : int
        The initial cloud and the free-space points are thinned (every n-th point) to at most
        this many points each.
    max_ground_truth_faces : int
        A larger ground-truth mesh is coarsened by vertex clustering on a grid until it has at
        most this many faces.
    ground_truth_opacity : float
        Opacity of the ground-truth mesh in the 3-D view.
    ground_truth_visible : bool
        Whether the ground truth is shown when the report opens (else toggled via the legend).
    disc_segments : int
        Polygon sides of each atlas chart disc.
    disc_opacity : float
        Opacity of the chart discs.
    colorscale : str
        Plotly / matplotlib colour scale of the variance (a name both know).
    view_height_px, convergence_height_px, campaign_height_px : int
        Heights of the interactive plots, pixels.
    png_dpi : int
        Resolution of the static PNG figures.
    png_max_faces : int
        ``surface.png`` draws ``surface.ply`` if it has per-vertex variance and at most this many
        faces, else the last (coarser) history frame.
    """

    coordinate_decimals: int = 4
    max_frames: int = 61
    max_cloud_points: int = 5000
    max_ground_truth_faces: int = 20000
    ground_truth_opacity: float = 0.25
    ground_truth_visible: bool = False
    disc_segments: int = 16
    disc_opacity: float = 0.55
    colorscale: str = "Viridis"
    view_height_px: int = 720
    convergence_height_px: int = 520
    campaign_height_px: int = 620
    png_dpi: int = 110
    png_max_faces: int = 30000

    def __post_init__(self):
        integer_at_least(self.coordinate_decimals, "ReportParams.coordinate_decimals", 1)
        integer_at_least(self.max_frames, "ReportParams.max_frames", 2)
        integer_at_least(self.max_cloud_points, "ReportParams.max_cloud_points", 1)
        integer_at_least(self.max_ground_truth_faces, "ReportParams.max_ground_truth_faces", 100)
        integer_at_least(self.disc_segments, "ReportParams.disc_segments", 3)
        for name in ("view_height_px", "convergence_height_px", "campaign_height_px"):
            integer_at_least(getattr(self, name), f"ReportParams.{name}", 100)
        integer_at_least(self.png_dpi, "ReportParams.png_dpi", 20)
        integer_at_least(self.png_max_faces, "ReportParams.png_max_faces", 1)
        _fraction(self.ground_truth_opacity, "ground_truth_opacity")
        _fraction(self.disc_opacity, "disc_opacity")
        _colorscale(self.colorscale)
