"""How fast bad input and reruns are answered: ``heritage3d run`` refusing a bad option
and a bad checkpoint before any stage, ``heritage3d batch`` giving up on a scheduler
that does not answer within ``--scheduler-timeout``, and a rerun of ``heritage3d
export`` with the same options (nothing recomputed). The tests check what is refused
and that nothing is recomputed; the seconds are reported here.

    python benchmarks/refusals.py [--repeat 3] [--markdown docs/benchmarks.md]
"""
from __future__ import annotations

import argparse
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _markdown import add_markdown_arg, md_table, write_section


def _seconds(argv: list, repeat: int, expect: int, says: str) -> float:
    """The best wall time of ``python -m heritage3d ARGV`` (a fresh process: imports
    included), which must exit ``expect`` with ``says`` in its output (the refusal timed is
    the one named)."""
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "heritage3d", *map(str, argv)], capture_output=True, text=True)
        best = min(best, time.perf_counter() - t)
        if r.returncode != expect or says not in r.stdout + r.stderr:
            raise SystemExit(f"{argv}: exit {r.returncode} (expected {expect}, saying {says!r}): {r.stderr[-500:]}")
    return best


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="Runs per case (the best is reported).")
    add_markdown_arg(ap)
    args = ap.parse_args()

    from heritage3d import export, fuse
    from heritage3d.synth import SynthConfig, main as synth
    from heritage3d.testing.workspace import workspace_from_gt

    root = Path(tempfile.mkdtemp(prefix="h3d_refusals_"))
    scene = synth(SynthConfig(views=12, width=320, height=240, seed=3, surface_points=30_000), root / "scene")
    bad = root / "bad.pth"
    bad.write_bytes(b"not a checkpoint")
    col = root / "collection" / "a"
    col.mkdir(parents=True)
    (col / "p.jpg").write_bytes((scene / "images" / "view_000.jpg").read_bytes())
    (col / "annotations.json").write_text("{}")  # masks given: the statue is to run, so the cluster is asked for
    ws = workspace_from_gt(scene, root / "ws")
    fuse.main({"meshes": False, "views": False}, ws, annotations=scene / "gt" / "annotations.json")
    export.main(None, ws, formats=["ply", "las"])
    cases = [
        ("run --format ply,obj (refused)", ["run", scene / "images", "-w", root / "w1", "--annotations",
                                            scene / "gt" / "annotations.json", "--format", "ply,obj"], 2,
         "formats: unknown obj"),
        ("run --model bad.pth (refused)", ["run", scene / "images", "-w", root / "w2", "--model", bad], 2,
         "not a torch checkpoint"),
        ("batch --scheduler (no answer, --scheduler-timeout 2)",
         ["batch", col.parent, "-o", root / "out", "--scheduler", f"tcp://127.0.0.1:{_free_port()}",
          "--scheduler-timeout", "2"], 2, "no Dask scheduler answered within 2 s"),
        ("export -w WS --format ply,las (same options: kept)", ["export", "-w", ws, "--format", "ply,las"], 0,
         "points.las"),
    ]
    rows = []
    for label, argv, expect, says in cases:
        rows.append([label, f"{_seconds(argv, args.repeat, expect, says):.2f}"])
        print(f"{label}: {rows[-1][1]} s")
    shutil.rmtree(root, ignore_errors=True)
    if args.markdown:
        write_section("refusals", [f"Best of {args.repeat} runs, each a fresh `python -m heritage3d` process "
                                   "(imports included):", md_table(["command", "wall s"], rows)],
                      title="Refusals and reruns", path=args.markdown, notes=args.markdown_note)


if __name__ == "__main__":
    main()
