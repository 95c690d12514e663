"""Human-readable summaries on stderr (rich tables). Nothing here goes to stdout."""

from __future__ import annotations

import numpy as np

_UNITS = {"s_u": "", "f_mm": "mm", "u0": "px", "v0": "px", "k1": "mm⁻²", "k2": "mm⁻⁴", "k3": "mm⁻⁶", "p1": "mm⁻¹", "p2": "mm⁻¹"}


def print_camera_summary(console, camera: dict, title: str = "calibration") -> None:
    """Parameters ± σ, RMS, per-view RMS and the worst points of a camera artefact."""
    if console is None:
        return
    from rich.table import Table

    intr, std = camera["intrinsics"], camera.get("std") or {}
    fixed = set(camera.get("fixed") or [])
    t = Table(title=f"{title}: {', '.join(camera.get('steps', []))}", title_justify="left")
    t.add_column("parameter")
    t.add_column("value", justify="right")
    t.add_column("± σ", justify="right")
    t.add_column("unit")
    for key, value in intr.items():
        s = std.get(key)
        t.add_row(key, f"{value:.10g}", "fixed" if key in fixed else ("—" if s is None else f"{s:.3g}"), _UNITS.get(key, ""))
    console.print(t)
    res = camera.get("residuals") or {}
    if res:
        console.print(
            f"RMS {res['rms_px']:.4f} px  (σ x {res['std_px'][0]:.4f}, y {res['std_px'][1]:.4f}; max {res['max_px']:.4f} px) "
            f"over {res['n_points']} points in {len(res['per_view'])} views"
        )
        pv = sorted(res["per_view"], key=lambda r: -r["rms_px"])
        shown = ", ".join(f"{r['view']} {r['rms_px']:.3f}" for r in pv[:8])
        console.print(f"per-view RMS (worst first, px): {shown}{' …' if len(pv) > 8 else ''}")
        worst = ", ".join(f"{w['view']}#{w['id']} {w['residual_px']:.3f}" for w in res.get("worst", [])[:5])
        console.print(f"worst points (px): {worst}")
    sol = camera.get("solver") or {}
    if sol:
        console.print(f"solver: {sol.get('message')} after {sol.get('iterations')} iterations")
        for c in sol.get("high_correlations") or []:
            console.print(
                f"[yellow]warning:[/] {c['a']} and {c['b']} are correlated (r = {c['r']:.4f}): the data hardly "
                f"separate them; consider --fix for one of them"
            )
