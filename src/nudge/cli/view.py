"""``nudge view FILE|demo``: a trace in the browser (:mod:`nudge.viz.viewer`, the ``viz`` extra).

``nudge view demo`` plans one guided chunk of the shipped sphere policy on the demo's
scene (:mod:`nudge.bench.sphere.trace`, seconds) and serves it; ``nudge view FILE``
serves a trace file (:mod:`nudge.viz.trace`: ``nudge view demo --save FILE`` writes
one, ``nudge bench libero-trace`` writes a LIBERO episode's). ``--export PAGE.html``
writes the scene as one self-contained HTML file instead of serving it, ``--screenshot
PAGE.png`` a picture of the page in headless Chromium; ``--set "chunk step=5"`` moves a
control first.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_arguments", "run", "parse_set", "DEMO"]

DEMO = "demo"  # the trace argument that plans the sphere demo's chunk instead of reading a file


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("trace", help=f"a trace file (.npz; docs/viewer.md), or '{DEMO}': one guided chunk of the "
                                 f"shipped sphere policy on the demo's scene")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (default 127.0.0.1: this host only)")
    p.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080)")
    p.add_argument("--save", type=Path, default=None, help="with 'demo': also write its trace to this .npz file")
    p.add_argument("--export", type=Path, default=None,
                   help="write the scene as one self-contained HTML file here and exit (no server)")
    p.add_argument("--screenshot", type=Path, default=None,
                   help="save a PNG of the page as headless Chromium draws it and exit (scripts/install_chromium.sh)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                   help="move a control first, e.g. --set 'chunk step=5' --set 'swept spheres=1' (repeatable)")
    p.add_argument("--open", action="store_true", help="open the page in the default browser")


def parse_set(items: list[str]) -> dict[str, float]:
    """``["chunk step=5"]`` -> ``{"chunk step": 5.0}``; a ``ValueError`` naming a malformed item."""
    out = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            if not sep or not name.strip():
                raise ValueError
            out[name.strip()] = float(value)
        except ValueError:
            raise ValueError(f"--set {item!r}: expected NAME=NUMBER, e.g. --set 'chunk step=5'") from None
    return out


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.port <= 65535:
        raise ValueError(f"--port must be in 1..65535, got {args.port}")
    if args.save is not None and args.trace != DEMO:
        raise ValueError(f"--save writes the trace of '{DEMO}'; {args.trace} is already a file")
    if args.trace != DEMO and not Path(args.trace).is_file():
        raise ValueError(f"{args.trace}: no such trace file (or give '{DEMO}')")
    from nudge.bench.kit.commands import check_writable
    from nudge.viz.viewer import require_viser

    if args.export is not None and args.screenshot is not None:
        raise ValueError("give --export or --screenshot, not both")
    sliders = parse_set(args.set)
    for flag, path in (("--save", args.save), ("--export", args.export), ("--screenshot", args.screenshot)):
        if path is not None:
            check_writable(flag, path, folder=False)
    require_viser()  # before the demo runs
    from nudge.viz.trace import load_trace, save_trace
    from nudge.viz.viewer import export_html, view

    if args.screenshot is not None:
        from nudge.viz.browser import chromium

        if chromium() is None:
            raise OSError("--screenshot needs headless Chromium: run scripts/install_chromium.sh")

    if args.trace == DEMO:
        import torch

        from nudge.bench.sphere.trace import demo_trace

        torch.set_num_threads(1)
        trace = demo_trace()
        if args.save is not None:
            print(f"wrote {save_trace(trace, args.save)}", file=sys.stderr)
    else:
        trace = load_trace(args.trace)
    if args.export is not None:
        print(f"wrote {export_html(trace, args.export, sliders)}", file=sys.stderr)
        return 0
    if args.screenshot is not None:
        from nudge.viz.browser import free_port, screenshot

        viewer = view(trace, host="127.0.0.1", port=free_port(), block=False, sliders=sliders)
        try:
            print(f"wrote {screenshot(viewer.url, args.screenshot)}", file=sys.stderr)
        finally:
            viewer.close()
        return 0
    print(f"serving {trace.meta.get('title') or args.trace} at http://{args.host}:{args.port} (Ctrl-C stops)",
          file=sys.stderr)
    view(trace, host=args.host, port=args.port, block=True, open_browser=args.open, sliders=sliders)
    return 0
