"""``heikkila cross-validate``: calibrate disjoint halves of the views and compare them."""

from __future__ import annotations

import click

from heikkila_cli.cli.options import check_files, output_option, quiet_option, stderr_console


@click.command(
    "cross-validate",
    epilog="""\b
Examples:
  heikkila cross-validate obs.json -o cv.json
  heikkila cross-validate obs.json -o cv.json --splits 10 --seed 3 --fix s_u=1
  heikkila cross-validate obs.json -o - -q | jq .inflation
""",
)
@click.argument("observations", metavar="OBSERVATIONS")
@output_option
@click.option("--splits", "k", type=click.IntRange(0, 1000), default=5, show_default=True, metavar="K",
              help="Random splits into halves, besides the even/odd split.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the random splits.")
@click.option("--fix", "fix", multiple=True, metavar="NAME[=VALUE][,…]", help="As for calibrate.")
@click.option("--radial-terms", type=click.IntRange(1, 3), default=2, show_default=True, help="As for calibrate.")
@click.option("--max-iter", type=click.IntRange(1, 100000), default=None, metavar="N",
              help="Levenberg–Marquardt iteration limit per start [default: 1000].")
@click.option("--board-warp", is_flag=True, help="As for calibrate: also estimate the target's bow.")
@quiet_option
def command(observations, output, k, seed, fix, radial_terms, max_iter, board_warp, quiet):
    """What a calibration is worth: calibrate disjoint halves of the views of OBSERVATIONS
    (the even/odd split and K seeded random splits), with the model calibrate would use,
    and compare the halves.

    Per parameter the artefact gives the half-to-half differences and their z-scores
    against the reported σ (z = Δ / √(σ_A² + σ_B²), standard normal when the σ are honest),
    the RMS of the z-scores, and the empirical σ-inflation factor (RMS of all z-scores: the
    factor by which the reported σ are too small). The projection difference between the
    halves' models over the whole image (px: RMS, max, and a grid for the heat map of
    `heikkila report`) says how far apart two calibrations from the same camera project.

    Needs at least 4 views. Exit status: 0 success, 2 bad input, 1 no split could be
    calibrated.
    """
    from heikkila_cli.artefacts import header, input_record, load_observations, write_artefact
    from heikkila_cli.cli.calibrate import parse_fix
    from heikkila_cli.errors import ComputationError, InputError
    from heikkila_cli.model.crossval import cross_validate
    from heikkila_cli.model.estimate import MAX_ITER, ViewData, fixed_set

    check_files([observations], [(output, "-o")])
    fixes = parse_fix(fix)
    obs = load_observations(observations)
    views = [ViewData(v.name, v.ids, v.object, v.image, v.normal) for v in obs.good_views]
    if len(views) < 4:
        raise InputError(f"cross-validation needs at least 4 views with points, found {len(views)}", observations)
    fixed = fixed_set(radial_terms, fixes.keys())
    values = {n: v for n, v in fixes.items() if v is not None}
    cv = cross_validate(views, obs.sensor, fixed, values, k=k, seed=seed,
                        max_iter=MAX_ITER if max_iter is None else max_iter, board_warp=board_warp)
    if not cv.splits:
        reason = cv.failed[0][1] if cv.failed else "no split"
        raise ComputationError(f"no split could be calibrated ({reason})", observations)
    art = cross_validation_to_dict(cv, seed, k)
    art = {**header("heikkila/cross-validation", [input_record(observations)] if observations != "-" else []), **art}
    write_artefact(output, art)
    console = stderr_console(quiet)
    if console is not None:
        print_cross_validation(console, art)


def _key(n: str) -> str:
    return "f_mm" if n == "f" else n


def cross_validation_to_dict(cv, seed: int, k: int) -> dict:
    from heikkila_cli.model.crossval import INFLATION_ILL, ill_determined

    return {
        "splits_requested": {"random": k, "seed": seed},
        "free_parameters": [_key(n) for n in cv.free],
        "board_warp": cv.board_warp,
        "inflation": cv.inflation,
        "inflation_threshold": INFLATION_ILL,
        "z_rms": {_key(n): v for n, v in cv.z_rms.items()},
        "whole_set": {
            "estimate": {_key(n): v for n, v in cv.params_all.items()},
            "std_reported": {_key(n): v for n, v in cv.std_reported.items()},
            "std_empirical": {_key(n): v for n, v in cv.std_empirical.items()},
            "note": "std_empirical = std_reported × max(1, RMS z) of the parameter",
        },
        "projection": {
            "rms_px_median": cv.projection_rms_px,
            "max_px": cv.projection_max_px,
            "note": "rays of half A's model through a grid of pixels, projected with half B's, after the best-fit "
                    "rotation between the two camera frames",
            "grid_u": cv.grid_u,
            "grid_v": cv.grid_v,
        },
        "ill_determined": ill_determined(cv),
        "splits": [
            {
                "name": r.name,
                "views_a": r.views_a,
                "views_b": r.views_b,
                "rms_px": [r.rms_a_px, r.rms_b_px],
                "difference": {_key(n): v for n, v in r.diff.items()},
                "z": {_key(n): v for n, v in r.z.items()},
                "projection_rms_px": r.projection_rms_px,
                "projection_max_px": r.projection_max_px,
                "projection_grid_px": r.projection_grid_px,
            }
            for r in cv.splits
        ],
        "failed": [{"split": s, "reason": why} for s, why in cv.failed],
    }


def print_cross_validation(console, art: dict) -> None:
    from rich.table import Table

    t = Table(title=f"cross-validation: {len(art['splits'])} splits into halves", title_justify="left")
    t.add_column("parameter")
    t.add_column("RMS z", justify="right")
    t.add_column("max |z|", justify="right")
    t.add_column("σ reported", justify="right")
    t.add_column("σ empirical", justify="right")
    whole = art.get("whole_set") or {}
    for n in list(art["z_rms"]):
        zs = [abs(s["z"][n]) for s in art["splits"] if s["z"].get(n) is not None]
        sr, se = (whole.get("std_reported") or {}).get(n), (whole.get("std_empirical") or {}).get(n)
        t.add_row(n, f"{art['z_rms'][n]:.3g}" if art["z_rms"].get(n) is not None else "—", f"{max(zs):.3g}" if zs else "—",
                  "—" if sr is None else f"{sr:.3g}", "—" if se is None else f"{se:.3g}")
    console.print(t)
    console.print(
        f"σ-inflation factor {art['inflation']:.3g} (≈ 1 when the reported σ are honest); projection difference "
        f"between halves: RMS {art['projection']['rms_px_median']:.3g} px (median over splits), max "
        f"{art['projection']['max_px']:.3g} px",
        soft_wrap=True,
    )
    for u in art.get("ill_determined") or []:
        console.print(f"[yellow]warning:[/] ill-determined: {u['why']}; {u['advice']}", soft_wrap=True)
    for f in art.get("failed") or []:
        console.print(f"[yellow]warning:[/] split {f['split']} failed: {f['reason']}", soft_wrap=True)
