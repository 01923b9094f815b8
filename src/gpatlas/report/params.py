"""Parameters of the reports (one frozen, validated dataclass for the whole stage)."""

from __future__ import annotations

from dataclasses import dataclass

from gpatlas._params import FRACTION, Boolean, Constraint, Integer, Params, param

__all__ = ["ReportParams"]


@dataclass(frozen=True)
class ColourScale(Constraint):
    """The name of a colour scale that plotly and matplotlib both know (any case)."""

    def accepts(self, value):
        import matplotlib
        from plotly.colors import named_colorscales

        known = isinstance(value, str) and value.lower() in named_colorscales() \
            and value.lower() in matplotlib.colormaps
        return known, value

    def describe(self) -> str:
        return "the name of a colour scale known to plotly and matplotlib (e.g. 'Viridis')"

    def invalid_examples(self) -> list:
        return ["no-such-colour-scale", 3, None]


#: Plot heights below this many pixels are refused.
_MIN_HEIGHT_PX = 100


@dataclass(frozen=True)
class ReportParams(Params):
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
    campaign_ground_truth_faces : int
        The same bound for the run reports a campaign report writes: every run of an object
        repeats its mesh, about 0.75 MB of HTML at 20,000 faces (half of a typical run
        report once plotly.js is shared).
    ground_truth_opacity : float
        Opacity of the ground-truth mesh in the 3-D view.
    ground_truth_visible : bool
        Whether the ground truth is shown when the report opens (else toggled via the legend).
    disc_segments : int
        Polygon sides of each atlas chart disc.
    disc_opacity : float
        Opacity of the chart discs.
    atlas_visible : bool
        Whether the atlas chart discs are shown when the report opens (else toggled via the
        legend); the tree and the chosen path are always shown.
    surface_opacity : float
        Opacity of the reconstruction when the report opens (below 1: the contacts behind it
        show through); buttons in the view switch it between 1, 0.6 and 0.3.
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

    coordinate_decimals: int = param(4, Integer(low=1))
    max_frames: int = param(61, Integer(low=2))
    max_cloud_points: int = param(5000, Integer(low=1))
    max_ground_truth_faces: int = param(20000, Integer(low=100))
    campaign_ground_truth_faces: int = param(5000, Integer(low=100))
    ground_truth_opacity: float = param(0.25, FRACTION)
    ground_truth_visible: bool = param(False, Boolean())
    disc_segments: int = param(16, Integer(low=3))
    disc_opacity: float = param(0.55, FRACTION)
    atlas_visible: bool = param(False, Boolean())
    surface_opacity: float = param(0.6, FRACTION)
    colorscale: str = param("Viridis", ColourScale())
    view_height_px: int = param(720, Integer(low=_MIN_HEIGHT_PX))
    convergence_height_px: int = param(520, Integer(low=_MIN_HEIGHT_PX))
    campaign_height_px: int = param(620, Integer(low=_MIN_HEIGHT_PX))
    png_dpi: int = param(110, Integer(low=20))
    png_max_faces: int = param(30000, Integer(low=1))
