"""Pictures people would rather look at than read: joint-angle, residual and gap plots, the
animated figure (GIF/MP4) and its strip, the browser viewer, the HTML quality report.
matplotlib loads only when a picture is drawn; names are imported on first use."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ._lazy import attach, by_module

_EXPORTS = by_module({
    "._render": (
        "plot_angles", "plot_gaps", "plot_methods", "plot_residuals", "render_animation",
        "render_strip",
    ),
    "._viewer": ("viewer_html", "viewer_server", "write_viewer"),
    "._report": ("report_html", "write_report"),
})
__getattr__, __dir__, __all__ = attach(__name__, _EXPORTS)

if TYPE_CHECKING:  # what type checkers and IDEs see: the same names, imported eagerly
    from ._render import plot_angles as plot_angles
    from ._render import plot_gaps as plot_gaps
    from ._render import plot_methods as plot_methods
    from ._render import plot_residuals as plot_residuals
    from ._render import render_animation as render_animation
    from ._render import render_strip as render_strip
    from ._report import report_html as report_html
    from ._report import write_report as write_report
    from ._viewer import viewer_html as viewer_html
    from ._viewer import viewer_server as viewer_server
    from ._viewer import write_viewer as write_viewer
