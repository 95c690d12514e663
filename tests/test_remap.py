"""Image correction tables (model/remap.py) against truths built here: the paper's eqs 4–6
written out in the test, and a scene whose measured image is made through the *inverse*
direction (certified Newton undistortion), so the tables and the image come from
independent code paths."""

from __future__ import annotations

import numpy as np
import pytest

from heikkila_cli.model.camera import IDX
from heikkila_cli.model.inverse import undistort_pixels
from heikkila_cli.model.remap import new_camera, remap_tables, same_camera
from synthetic import SONY, TABLE1

STRONG = TABLE1.copy()
STRONG[IDX["k1"]] *= 3.0


def forward_pixels(xt, yt, p, sensor):
    """Eqs 4–6 from the paper, written out: corrected metric (mm) → measured pixels."""
    s_u, u0, v0, k1, k2, p1, p2 = (p[IDX[n]] for n in ("s_u", "u0", "v0", "k1", "k2", "p1", "p2"))
    r2 = xt**2 + yt**2
    du = xt * (k1 * r2 + k2 * r2**2) + 2 * p1 * xt * yt + p2 * (r2 + 2 * xt**2)
    dv = yt * (k1 * r2 + k2 * r2**2) + p1 * (r2 + 2 * yt**2) + 2 * p2 * xt * yt
    return sensor.Du * s_u * (xt + du) + u0, sensor.Dv * (yt + dv) + v0


@pytest.mark.parametrize("params", [TABLE1, STRONG], ids=["table1", "strong"])
def test_tables_are_the_forward_model(params):
    out = same_camera(params, SONY)
    assert out.size == SONY.image_size
    map_x, map_y = remap_tables(params, SONY, out)
    h, w = map_x.shape
    assert (w, h) == SONY.image_size and map_x.dtype == np.float32
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    xt = (uu - params[IDX["u0"]]) / (SONY.Du * params[IDX["s_u"]])
    yt = (vv - params[IDX["v0"]]) / SONY.Dv
    eu, ev = forward_pixels(xt, yt, params, SONY)
    # float32 tables of values up to ~800 px hold ~6e-5 px; a 0.01 px shift is 150× that
    assert np.max(np.abs(map_x - eu)) < 1.5e-4
    assert np.max(np.abs(map_y - ev)) < 1.5e-4


def _scene(xt, yt):
    """A smooth pattern on the corrected metric image plane (mm), wavelengths ≈ 60 px."""
    return 100.0 + 60.0 * np.sin(xt * 8.0 + 0.3) * np.cos(yt * 6.5 - 0.2) + 20.0 * np.sin(5.0 * (xt + yt))


def test_remapped_image_shows_the_scene_at_its_pinhole_position():
    """Measured image made via undistortion (Newton), corrected via the tables (forward):
    the output must show the scene where a pinhole camera would. A 0.1 px shift of the
    tables changes the output by 0.23 grey levels RMS. Interpolated with scipy's cubic
    spline at the exact positions (cv2.remap rounds positions to 1/32 px)."""
    from scipy.ndimage import map_coordinates

    p = STRONG
    w, h = SONY.image_size
    uu, vv = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    ucor, vcor, ok, _ = undistort_pixels(uu.ravel(), vv.ravel(), p, SONY, "exact")
    assert ok.all()
    out = same_camera(p, SONY)
    measured = _scene((ucor - out.c_u) / out.a_u, (vcor - out.c_v) / out.a_v).reshape(h, w)
    map_x, map_y = remap_tables(p, SONY, out)

    def remap(mx, my):
        return map_coordinates(measured.astype(float), [my, mx], order=3, mode="constant", cval=np.nan)

    corrected = remap(map_x.astype(float), map_y.astype(float))
    truth = _scene((uu - out.c_u) / out.a_u, (vv - out.c_v) / out.a_v)
    inside = np.isfinite(corrected)
    inside[:3, :] = inside[-3:, :] = inside[:, :3] = inside[:, -3:] = False
    assert inside.mean() > 0.8
    err = corrected[inside] - truth[inside]
    # measured 3e-5 grey levels RMS (float32 tables hold positions to ~6e-5 px); 1e-3 grey
    # levels is a table error of ~0.0005 px
    assert np.sqrt(np.mean(err**2)) < 1e-3
    # the same comparison with the tables shifted by 0.1 px must fail it
    shifted = remap(map_x + 0.1, map_y.astype(float))
    err_s = shifted[inside] - truth[inside]
    assert np.sqrt(np.nanmean(err_s**2)) > 0.1


@pytest.mark.parametrize("alpha", [0.0, 1.0])
def test_new_camera_alpha(alpha):
    """alpha = 0: every output pixel samples inside the measured image; alpha = 1: every
    measured pixel lands inside the output image."""
    p = STRONG
    w, h = SONY.image_size
    out, n_bad = new_camera(p, SONY, alpha)
    assert n_bad == 0 and out.size == (w, h)
    # the camera's aspect ratio is kept
    assert out.a_u / out.a_v == pytest.approx(SONY.Du * p[IDX["s_u"]] / SONY.Dv, rel=1e-12)
    map_x, map_y = remap_tables(p, SONY, out)
    inside = (map_x >= -0.5) & (map_x <= w - 0.5) & (map_y >= -0.5) & (map_y <= h - 0.5)
    if alpha == 0.0:
        assert inside.all()
        # and tight: the output is not needlessly small (it reaches the measured image's edge)
        margin = np.minimum.reduce([map_x + 0.5, w - 0.5 - map_x, map_y + 0.5, h - 0.5 - map_y])
        assert margin.min() < 1.0
    else:
        assert not inside.all()  # the corners of the output show nothing
        bu = np.concatenate([np.arange(w), np.full(h, w - 1), np.arange(w), np.zeros(h)]).astype(float)
        bv = np.concatenate([np.zeros(w), np.arange(h), np.full(w, h - 1), np.arange(h)]).astype(float)
        uc, vc, ok, _ = undistort_pixels(bu, bv, p, SONY, "exact")
        xo = out.a_u * (uc - p[IDX["u0"]]) / (SONY.Du * p[IDX["s_u"]]) + out.c_u
        yo = out.a_v * (vc - p[IDX["v0"]]) / SONY.Dv + out.c_v
        assert ok.all()
        assert xo.min() >= -0.5 - 0.6 and xo.max() <= w - 0.5 + 0.6
        assert yo.min() >= -0.5 - 0.6 and yo.max() <= h - 0.5 + 0.6
        # and tight: the measured outline reaches the output's edge on some side
        assert min(xo.min() + 0.5, w - 0.5 - xo.max(), yo.min() + 0.5, h - 0.5 - yo.max()) < 1.0


def test_new_camera_rejects_alpha_outside_0_1():
    with pytest.raises(ValueError, match="alpha"):
        new_camera(TABLE1, SONY, 1.5)
