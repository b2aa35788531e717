"""Figures (matplotlib, imported lazily): robots as spheres, analytic obstacles; trace files
(:mod:`nudge.viz.trace`) and the browser viewer of one (:mod:`nudge.viz.viewer`, the ``viz`` extra,
imported when called)."""

from nudge.viz.scene import draw_robot, draw_world, plot_scene
from nudge.viz.trace import RunTrace, load_trace, save_trace, trace_guided_run


def view(trace, **kwargs):
    """:func:`nudge.viz.viewer.view`: serve a trace in the browser (needs the ``viz`` extra)."""
    from nudge.viz.viewer import view as _view

    return _view(trace, **kwargs)

__all__ = ["draw_robot", "draw_world", "plot_scene", "RunTrace", "load_trace", "save_trace", "trace_guided_run",
           "view"]
