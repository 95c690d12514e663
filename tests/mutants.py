#!/usr/bin/env python
"""Planted bugs: does the test suite notice what a user would notice?

Run by hand (not collected by pytest, not run in CI), from the repository root:

    python tests/mutants.py              # every mutant (about 10 minutes on 2 cores)
    python tests/mutants.py --list       # the mutants and the tests run against each
    python tests/mutants.py pose_centre sigma_dof   # some of them

The repository is copied to a temporary directory (the working tree is never touched). Each
mutant is one small source substitution, applied to a fresh copy of the package; a
substitution whose anchor text is missing (or found a different number of times) fails
loudly, so a mutant cannot silently stop testing anything when the source changes. The tests
that should catch the bug are run against the mutated copy; the mutant is *killed* when they
fail. It must be killed by at least two tests. The tests are first run once against the
unmutated copy: they must all pass there.

The exit status is 0 when every mutant is killed by at least two tests, 1 otherwise, 2 when
an anchor is missing or the unmutated tests fail.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PKG = "heikkila_cli"


@dataclass
class Mutant:
    name: str
    what: str
    edits: list  # (path relative to the package, old text, new text, expected count or None: ≥ 1)
    tests: list = field(default_factory=list)  # pytest node ids relative to the repository


M = Mutant
MUTANTS = [
    M("p1_sign", "sign of p1 in eq 5 (forward model)",
      [("model/camera.py", "ud = ut * (1.0 + radial) + 2.0 * p1 * ut * vt", "ud = ut * (1.0 + radial) - 2.0 * p1 * ut * vt", 1),
       ("model/camera.py", "vd = vt * (1.0 + radial) + p1 * (r2", "vd = vt * (1.0 + radial) - p1 * (r2", 1)],
      ["tests/test_camera.py::test_distortion_matches_eq18_polynomial", "tests/test_camera.py::test_projection_against_opencv",
       "tests/test_export.py::test_opencv_export_reprojects_exactly", "tests/test_report.py::test_distortion_field_is_distorted_minus_undistorted"]),
    M("p2_sign", "sign of p2 in eq 5 (forward model)",
      [("model/camera.py", "+ p2 * (r2 + 2.0 * ut * ut)", "- p2 * (r2 + 2.0 * ut * ut)", 1),
       ("model/camera.py", "+ 2.0 * p2 * ut * vt\n", "- 2.0 * p2 * ut * vt\n", 1)],
      ["tests/test_camera.py::test_distortion_matches_eq18_polynomial", "tests/test_camera.py::test_projection_against_opencv",
       "tests/test_export.py::test_opencv_export_reprojects_exactly", "tests/test_report.py::test_distortion_field_is_distorted_minus_undistorted"]),
    M("du_dv_swapped", "D_u and D_v exchanged",
      [("model/camera.py", "return self.image_size[0] / self.sensor_size_mm[0]", "return self.image_size[1] / self.sensor_size_mm[1]", 1),
       ("model/camera.py", "return self.image_size[1] / self.sensor_size_mm[1]\n\n    @property\n    def width",
        "return self.image_size[0] / self.sensor_size_mm[0]\n\n    @property\n    def width", 1)],
      ["tests/test_export.py::test_opencv_matrix_entries", "tests/test_fields.py::test_header_camera_and_bookkeeping_fields",
       "tests/test_camera.py::test_projection_against_opencv"]),
    M("s_u_dropped", "s_u left out of eq 6",
      [("model/camera.py", "return sensor.Du * s_u * ud + u0, sensor.Dv * vd + v0", "return sensor.Du * ud + u0, sensor.Dv * vd + v0", 1)],
      ["tests/test_camera.py::test_projection_against_opencv", "tests/test_export.py::test_opencv_export_reprojects_exactly",
       "tests/test_estimate.py::test_planar_views_noise_free"]),
    M("k2_r3", "radial term k2·r³ instead of k2·r⁴",
      [("model/camera.py", "radial = r2 * (k1 + r2 * (k2 + r2 * k3))\n    ud =", "radial = r2 * (k1 + np.sqrt(r2) * (k2 + r2 * k3))\n    ud =", 1)],
      ["tests/test_camera.py::test_distortion_matches_eq18_polynomial", "tests/test_camera.py::test_projection_against_opencv",
       "tests/test_report.py::test_distortion_field_is_distorted_minus_undistorted"]),
    M("sigma2_scaling", "σ̂² per point instead of per coordinate (σ √2 small)",
      [("model/estimate.py", "sigma2 = cost / dof", "sigma2 = cost / (2 * dof)", 1)],
      ["tests/test_fields.py", "tests/test_estimate.py::test_reported_sigma_is_honest"]),
    M("sigma_dof", "σ̂² = Σr²/2N instead of Σr²/(2N − P)",
      [("model/estimate.py", "sigma2 = cost / dof", "sigma2 = cost / (2 * n_pts)", 1)],
      ["tests/test_fields.py"]),
    M("pose_sigma_no_s2", "pose σ computed without σ̂²",
      [("model/estimate.py", "pose_std = list(np.sqrt(np.maximum(sigma2 * diag_k, 0.0)))",
        "pose_std = list(np.sqrt(np.maximum(diag_k, 0.0)))", 1)],
      ["tests/test_fields.py"]),
    M("pose_centre", "camera centre −R·t instead of −Rᵀ·t",
      [("artefacts.py", 'centres = -np.einsum("vji,vj->vi", R, T)', 'centres = -np.einsum("vij,vj->vi", R, T)', 1)],
      ["tests/test_fields.py", "tests/test_calibrate_cli.py::test_import_and_calibrate_single_cube_view"]),
    M("angles_order", "angles_deg written as κ, φ, ω",
      [("artefacts.py", "angles = np.degrees(eulers_from_matrices(R))", "angles = np.degrees(eulers_from_matrices(R))[:, ::-1]", 1)],
      ["tests/test_fields.py", "tests/test_calibrate_cli.py::test_import_and_calibrate_single_cube_view"]),
    M("residual_sign", "residuals written as model − observed",
      [("model/estimate.py", "res = -e.reshape(-1, 2)", "res = e.reshape(-1, 2)", 1)],
      ["tests/test_fields.py", "tests/test_calibrate_cli.py::test_reject_outliers_option"]),
    M("rms_per_coordinate", "rms_px over coordinates instead of over points (√2 small)",
      [("camera_artefact.py", '"rms_px": float(np.sqrt(np.mean(norms**2))),', '"rms_px": float(np.sqrt(np.mean(allr**2))),', 1)],
      ["tests/test_fields.py", "tests/test_correct_bias.py::test_acceptance_planar_grid",
       "tests/test_correct_bias.py::test_acceptance_3d_corner_single_view"]),
    M("bias_sign", "step 3 applies U + Δ instead of U − Δ",
      [("model/circles.py", "offs = offsets_for(params, poses)\n        corrected = [_with_image(v, v.image - o)",
        "offs = offsets_for(params, poses)\n        corrected = [_with_image(v, v.image + o)", 1)],
      ["tests/test_correct_bias.py", "tests/test_run.py::test_demo_meets_the_ground_truth_and_second_run_is_fast"]),
    M("inverse_a2_dropped", "a2 left out of eq 21",
      [("model/inverse.py", '    """Eqs 21–22 with coefficients ``a`` (8,): distorted (ũ\', ṽ\') → corrected (ũ, ṽ), mm."""\n',
        '    """Eqs 21–22 with coefficients ``a`` (8,): distorted (ũ\', ṽ\') → corrected (ũ, ṽ), mm."""\n'
        '    a = np.array(a, dtype=float).reshape(-1)\n    a[1] = 0.0\n', 1)],
      ["tests/test_inverse.py::test_paper_experiment_table1", "tests/test_undistort.py::test_points_csv_round_trip",
       "tests/test_undistort.py::test_fit_inverse_artefact",
       "tests/test_report.py::test_inverse_residual_grid_table1_below_a_thousandth_of_a_pixel"]),
    M("one_newton_step", "undistortion stops after one Newton step",
      [("model/inverse.py", "tol_px: float = 1e-10, max_iter: int = 50,", "tol_px: float = 1e-10, max_iter: int = 1,", 2)],
      ["tests/test_inverse.py::test_round_trip_whole_image", "tests/test_undistort.py::test_points_csv_round_trip",
       "tests/test_undistort.py::test_points_observations_artefact"]),
    M("binary_centroid", "dot centre from a thresholded (binary) image, not the grey-level deficit",
      [("detect/centroid.py", "        return (b - values) * (bg[0] / np.maximum(b, 1e-6)) if bg[0] > 1.0 else b - values",
        "        return float((b - values) > 0.5 * (b - 40.0)) * 160.0", 1)],
      ["tests/test_detect.py::test_synthetic_views_all_found_and_centres_within_0_01_px",
       "tests/test_detect.py::test_uneven_illumination_and_clutter", "tests/test_detect.py::test_uneven_illumination_moves_no_centre"]),
    M("origin_half_px", "detected centres shifted by +0.5 px (pixel-corner origin)",
      [("detect/__init__.py", "meas.centre[ok], meas.ellipse[ok]", "meas.centre[ok] + 0.5, meas.ellipse[ok]", None)],
      ["tests/test_detect.py::test_synthetic_views_all_found_and_centres_within_0_01_px",
       "tests/test_detect.py::test_real_images_all_found_and_consistent_with_opencv",
       "tests/test_run.py::test_demo_meets_the_ground_truth_and_second_run_is_fast"]),
    M("illumination", "uneven-illumination division removed from the deficit",
      [("detect/centroid.py", "        return (b - values) * (bg[0] / np.maximum(b, 1e-6)) if bg[0] > 1.0 else b - values",
        "        return b - values", 1)],
      ["tests/test_detect.py::test_uneven_illumination_and_clutter", "tests/test_detect.py::test_uneven_illumination_moves_no_centre",
       "tests/test_run.py::test_demo_meets_the_ground_truth_and_second_run_is_fast"]),
    M("float_digits", "artefact floats written with 7 significant digits instead of 15",
      [("artefacts.py", "FLOAT_DIGITS = 15", "FLOAT_DIGITS = 7", 1)],
      ["tests/test_export.py::test_import_round_trip_with_camera_config", "tests/test_undistort.py::test_points_observations_artefact",
       "tests/test_fields.py"]),
    M("opencv_p1_p2", "OpenCV export with p1 and p2 exchanged",
      [("opencv.py", 'p[IDX["p1"]] * f, p[IDX["p2"]] * f,', 'p[IDX["p2"]] * f, p[IDX["p1"]] * f,', 1)],
      ["tests/test_export.py::test_opencv_export_reprojects_exactly", "tests/test_export.py::test_opencv_matrix_entries",
       "tests/test_undistort.py::test_images_match_cv2_undistort_with_exported_parameters"]),
    M("remap_shift", "image remap grid shifted by +0.1 px",
      [("model/remap.py", "uu = np.arange(w, dtype=float)\n", "uu = np.arange(w, dtype=float) + 0.1\n", 1)],
      ["tests/test_undistort.py::test_images_match_cv2_undistort_with_exported_parameters",
       "tests/test_undistort.py::test_remap_tables_are_the_forward_model", "tests/test_remap.py"]),
    M("ellipse_for_centroid", "the centroid model replaced by the paper's ellipse model (distortion ignored)",
      [("model/circles.py", "def _centroid(C, N, radius, R, t, params, sensor, n_samples=None):\n    return centroid_bias(C, N, radius, R, t, params, sensor, n_samples=n_samples)",
        "def _centroid(C, N, radius, R, t, params, sensor, n_samples=None):\n    return ellipse_bias(C, N, radius, R, t, params, sensor)", 1)],
      ["tests/test_correct_bias.py::test_centroid_model_recovers_the_camera", "tests/test_correct_bias.py::test_acceptance_planar_grid",
       "tests/test_circles.py::test_zero_bias_for_fronto_parallel_dots_without_distortion"]),
]


def _copy_repo(dest: str) -> None:
    ignore = shutil.ignore_patterns(".git", "runs", "__pycache__", ".pytest_cache", ".hypothesis", "*.pyc")
    for name in os.listdir(REPO):
        if name in (".git", "runs", ".pytest_cache", ".hypothesis"):
            continue
        src = os.path.join(REPO, name)
        if os.path.isdir(src):
            shutil.copytree(src, os.path.join(dest, name), ignore=ignore, symlinks=True)
        else:
            shutil.copy2(src, os.path.join(dest, name))


def apply(mutant: Mutant, pkg_dir: str) -> None:
    """Apply the substitutions to the package at ``pkg_dir``; raise if an anchor is off."""
    for rel, old, new, count in mutant.edits:
        path = os.path.join(pkg_dir, rel)
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
        found = text.count(old)
        if found != count and not (count is None and found >= 1):
            raise SystemExit(f"mutants.py: {mutant.name}: anchor found {found} times (expected {count}) "
                             f"in {PKG}/{rel}:\n    {old!r}\nupdate the mutant to the current source")
        with open(path, "w", encoding="utf-8") as fh:
            fh.write(text.replace(old, new))


def present(tests: list, root: str = REPO) -> list:
    """The tests whose file exists (a mutant may name a test file another branch adds)."""
    return [t for t in tests if os.path.isfile(os.path.join(root, t.split("::")[0]))]


def run_tests(work: str, tests: list, timeout: float) -> tuple[set, str]:
    """Run pytest on ``tests`` in ``work``; returns (failed node ids, summary line)."""
    env = dict(os.environ, PYTHONPATH=work, PYTHONDONTWRITEBYTECODE="1")
    real = os.path.join(os.path.dirname(REPO), "shared", "real-images")
    if "HEIKKILA_REAL_IMAGES" not in env and os.path.isdir(real):
        env["HEIKKILA_REAL_IMAGES"] = real
    cmd = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "--tb=no", "-rfE",
           *tests]
    try:
        p = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return {"(timeout)"}, "timeout"
    failed = set()
    for line in p.stdout.splitlines():
        m = re.match(r"(FAILED|ERROR) (\S+)", line)
        if m:
            failed.add(m.group(2).split("[")[0] if "[" in m.group(2) else m.group(2))
    tail = [l for l in p.stdout.strip().splitlines() if l.strip()]
    summary = tail[-1] if tail else p.stderr.strip()[-200:]
    if p.returncode not in (0, 1) and not failed:
        failed.add(f"(pytest exit {p.returncode})")
    return failed, summary


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("names", nargs="*", help="mutants to run (default: all)")
    ap.add_argument("--list", action="store_true", help="list the mutants and their tests")
    ap.add_argument("--skip-baseline", action="store_true", help="do not run the tests on the unmutated copy first")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per mutant (a timeout counts as a kill)")
    args = ap.parse_args(argv)
    chosen = [m for m in MUTANTS if not args.names or m.name in args.names]
    for m in chosen:
        missing = sorted(set(m.tests) - set(present(m.tests)))
        if missing:
            print(f"{m.name}: not in this tree, skipped: {', '.join(missing)}", file=sys.stderr)
        m.tests = present(m.tests)
    unknown = set(args.names) - {m.name for m in MUTANTS}
    if unknown:
        ap.error(f"unknown mutant(s): {', '.join(sorted(unknown))}")
    if args.list:
        for m in chosen:
            print(f"{m.name}: {m.what}")
            for t in m.tests:
                print(f"    {t}")
        return 0
    tmp = tempfile.mkdtemp(prefix="heikkila-mutants-")
    work = os.path.join(tmp, "repo")
    os.makedirs(work)
    try:
        _copy_repo(work)
        pristine = os.path.join(tmp, "pristine")
        shutil.copytree(os.path.join(work, PKG), pristine)
        # every anchor must be there before anything runs
        for m in chosen:
            scratch = os.path.join(tmp, "check")
            shutil.copytree(pristine, scratch)
            apply(m, scratch)
            shutil.rmtree(scratch)
        all_tests = sorted({t for m in chosen for t in m.tests})
        if not args.skip_baseline:
            t0 = time.perf_counter()
            failed, summary = run_tests(work, all_tests, args.timeout * 2)
            print(f"unmutated: {summary} ({time.perf_counter() - t0:.0f} s)", flush=True)
            if "skipped" in summary:
                print("  (a skipped test kills nothing: the real-photograph test needs ../shared/real-images "
                      "or $HEIKKILA_REAL_IMAGES)", flush=True)
            if failed:
                print("the tests must pass on the unmutated source first:", *sorted(failed), sep="\n    ")
                return 2
        rows = []
        for m in chosen:
            shutil.rmtree(os.path.join(work, PKG))
            shutil.copytree(pristine, os.path.join(work, PKG))
            apply(m, os.path.join(work, PKG))
            t0 = time.perf_counter()
            failed, summary = run_tests(work, m.tests, args.timeout)
            dt = time.perf_counter() - t0
            verdict = "killed" if len(failed) >= 2 else ("WEAK (one test)" if failed else "SURVIVED")
            rows.append((m, failed, verdict, dt))
            print(f"{m.name:<22} {verdict:<16} {len(failed)} test(s) failed, {dt:.0f} s", flush=True)
        print()
        print("| mutant | planted bug | tests that fail | verdict |")
        print("|---|---|---|---|")
        for m, failed, verdict, dt in rows:
            names = ", ".join(sorted(f.replace("tests/", "") for f in failed)) or "—"
            print(f"| {m.name} | {m.what} | {len(failed)}: {names} | {verdict} |")
        bad = [m.name for m, failed, _, _ in rows if len(failed) < 2]
        print(f"\n{len(rows) - len(bad)} of {len(rows)} mutants killed by at least two tests"
              + (f"; not: {', '.join(bad)}" if bad else ""))
        return 1 if bad else 0
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
