"""What a camera artefact is worth, in words: its status (ok / ill-determined) with the
reasons and advice, and the units its parameters are in. Pure data, no heavy imports.
"""

from __future__ import annotations

OK, ILL, FAILED = "ok", "ill-determined", "failed"


def ill_reasons(camera: dict | None, cross_validation: dict | None = None) -> list[dict]:
    """The ill-determined tests a camera artefact (its ``solver.ill_determined``) and a
    cross-validation artefact (its ``ill_determined``) failed: [{test, why, advice}]."""
    out = []
    for src in ((camera or {}).get("solver") or {}, cross_validation or {}):
        for r in src.get("ill_determined") or []:
            if isinstance(r, dict):
                out.append(r)
    return out


def status(failed: bool, reasons: list[dict]) -> str:
    return FAILED if failed else (ILL if reasons else OK)


def advice(reasons: list[dict]) -> list[str]:
    """The distinct pieces of advice, in order."""
    seen: list[str] = []
    for r in reasons:
        a = r.get("advice")
        if a and a not in seen:
            seen.append(a)
    return seen


def pixel_units(camera_config: dict | None) -> bool:
    """True when the chip size is unknown and given as the image size (D_u = D_v = 1): then
    f is in px and k1, k2, k3, p1, p2 in px⁻², px⁻⁴, px⁻⁶, px⁻¹."""
    c = camera_config or {}
    size, chip = c.get("image_size"), c.get("sensor_size_mm")
    try:
        return [float(x) for x in size] == [float(x) for x in chip]
    except (TypeError, ValueError):
        return False


def units(camera_config: dict | None) -> dict[str, str]:
    """Unit of each intrinsic (artefact keys) for a camera config."""
    L = "px" if pixel_units(camera_config) else "mm"
    return {"s_u": "", "f_mm": L, "u0": "px", "v0": "px", "k1": f"{L}⁻²", "k2": f"{L}⁻⁴", "k3": f"{L}⁻⁶",
            "p1": f"{L}⁻¹", "p2": f"{L}⁻¹"}
