"""`catfree3d annotate`: label 3D boxes in the browser, starting from 2D boxes and the model's prediction.

Starts a local web app (127.0.0.1 unless --host and --allow-remote say otherwise), prints its address and serves
until interrupted (Ctrl+C). Labels are saved to --out after every change (Omni3D JSON, atomic writes) and an
existing --out is resumed. Needs the ``annotate`` extra: ``pip install 'catfree3d[annotate]'``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from catfree3d.errors import InputError


def annotate(
    images: list[str] = typer.Argument(..., help="Image files, folders or quoted glob patterns."),
    boxes: Optional[Path] = typer.Option(
        None, "--boxes", help="2D boxes in any format `catfree3d predict` reads (default: none, draw them)."
    ),
    out: Path = typer.Option(..., "--out", help="Labels file (Omni3D JSON), saved after every change; resumed."),
    export: Optional[Path] = typer.Option(
        None, "--export", help="Where Export writes the accepted objects (default: <out stem>.accepted.json)."
    ),
    depth: Optional[float] = typer.Option(None, "--depth", help="Depth (m) of boxes without their own depth."),
    depth_map: Optional[Path] = typer.Option(
        None, "--depth-map", help="Metric depth map (16-bit PNG mm or .npy m); a folder of <stem>.png/.npy."
    ),
    intrinsics: Optional[str] = typer.Option(None, "--intrinsics", help="fx,fy,cx,cy in pixels."),
    K_file: Optional[Path] = typer.Option(None, "--K", help='K.json: a 3x3 list, {"K": ...} or {fx, fy, cx, cy}.'),
    fov: Optional[float] = typer.Option(None, "--fov", help="Horizontal field of view (deg); default 60 deg."),
    host: str = typer.Option("127.0.0.1", "--host", help="Address to listen on (loopback only by default)."),
    port: int = typer.Option(8321, "--port", help="Port (0: any free port)."),
    allow_remote: bool = typer.Option(False, "--allow-remote", help="Allow a --host other machines can reach."),
    bundle: Optional[Path] = typer.Option(None, "--bundle", help="Model bundle folder (default: the shipped one)."),
    samples: Optional[int] = typer.Option(
        None, "--samples", help="Proposals sampled per object (default: the bundle's spec)."
    ),
    seed: int = typer.Option(0, "--seed", help="Noise seed."),
    threads: Optional[int] = typer.Option(None, "--threads", help="onnxruntime intra-op threads."),
) -> None:
    """Label 3D boxes in the browser: the model predicts, you set the depth, turn, nudge and accept."""
    from catfree3d.annotate.serve import check_host, check_port

    check_host(host, allow_remote)
    check_port(host, port)
    if depth is not None and depth_map is not None:
        raise InputError("give --depth or --depth-map, not both")
    try:
        import fastapi  # noqa: F401 - the annotate extra
        import uvicorn  # noqa: F401
    except ImportError as exc:
        raise InputError(f"annotate needs the annotate extra: pip install 'catfree3d[annotate]' ({exc})") from None
    from catfree3d.annotate.load import Inputs
    from catfree3d.annotate.serve import AppServer, open_session

    inputs = Inputs(images=images, boxes=boxes, depth=depth, depth_map=depth_map, intrinsics=intrinsics,
                    K_file=K_file, fov=fov)
    opened = open_session(inputs, out, export=export, bundle=bundle, threads=threads, samples=samples, seed=seed)
    server = AppServer(opened, host=host, port=port)
    server.run(on_ready=lambda url: typer.echo(f"catfree3d annotate: open {url}  (labels: {out}; Ctrl+C stops)"))


def register(app: typer.Typer) -> None:
    """Add ``annotate`` to the app."""
    app.command("annotate")(annotate)
