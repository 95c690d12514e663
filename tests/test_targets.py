"""targets.py against truths derived by hand: OpenCV's object-point order for circle grids
(id = row·cols + col; a symmetric grid at (j·s, i·s, 0), an asymmetric one at
((2j + i mod 2)·s, i·s, 0) as OpenCV's calibration sample lays out CALIB_CB_ASYMMETRIC_GRID),
the cube faces' coordinates written out from the geometry the config comments describe
(an independent reading, not the code's rotation), the symmetry groups of small lattices
counted by hand, and the parser's error messages naming the offending key."""

from __future__ import annotations

import copy
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cli_util import REPO
from heikkila_cli.artefacts import load_data
from heikkila_cli.errors import InputError
from heikkila_cli.targets import (CircleGrid, MultiGrid, PointTarget, is_3d, planar_symmetries,
                                  target_from_dict)

TARGETS = os.path.join(REPO, "configs", "targets")


def _load(name):
    path = os.path.join(TARGETS, name)
    return target_from_dict(load_data(path), path)


def _grid(**kw):
    d = {"type": "symmetric-circle-grid", "rows": 3, "cols": 4, "spacing_mm": 10.0, "dot_radius_mm": 2.0}
    d.update(kw)
    return d


# ------------------------------------------------------------------ planar circle grids


def test_symmetric_grid_points_written_out():
    """3 rows × 4 cols, 10 mm: id = i·4 + j at (10 j, 10 i, 0), listed literally."""
    g = target_from_dict(_grid(), "t.yaml")
    truth = np.array([[0, 0, 0], [10, 0, 0], [20, 0, 0], [30, 0, 0],
                      [0, 10, 0], [10, 10, 0], [20, 10, 0], [30, 10, 0],
                      [0, 20, 0], [10, 20, 0], [20, 20, 0], [30, 20, 0]], float)
    assert isinstance(g, CircleGrid) and not g.asymmetric
    assert g.n_points == 12 and g.pattern_size == (4, 3)
    assert np.array_equal(g.object_points(), truth)
    assert np.array_equal(g.ids(), np.arange(12))
    assert np.array_equal(g.normals(), np.tile([0.0, 0.0, 1.0], (12, 1)))
    assert g.polarity == "dark-on-light" and not is_3d(g)


def test_asymmetric_grid_points_written_out():
    """OpenCV's asymmetric layout, 3 rows × 2 cols, s = 5: odd rows shifted by s."""
    g = target_from_dict(_grid(type="asymmetric-circle-grid", rows=3, cols=2, spacing_mm=5.0, dot_radius_mm=1.0),
                         "t.yaml")
    truth = np.array([[0, 0, 0], [10, 0, 0],
                      [5, 5, 0], [15, 5, 0],
                      [0, 10, 0], [10, 10, 0]], float)
    assert g.asymmetric and g.pattern_size == (2, 3)
    assert np.array_equal(g.object_points(), truth)


def test_bundled_acircles_4x11_matches_opencv_layout():
    """configs/targets/acircles_4x11.yaml: OpenCV's sample board, loop order i (rows) outer."""
    g = _load("acircles_4x11.yaml")
    truth = [((2 * j + i % 2) * 20.0, i * 20.0, 0.0) for i in range(11) for j in range(4)]
    assert g.pattern_size == (4, 11) and g.n_points == 44
    assert np.array_equal(g.object_points(), np.array(truth))
    # the nearest neighbours are the diagonal ones, √2·s apart (what the overlap check uses)
    P = g.object_points()
    d = np.linalg.norm(P[:, None] - P[None], axis=2) + np.eye(44) * 1e9
    assert d.min() == pytest.approx(20.0 * np.sqrt(2.0), abs=1e-12)


def test_bundled_circles_11x8():
    g = _load("circles_11x8.yaml")
    P = g.object_points()
    assert g.pattern_size == (11, 8) and len(P) == 88
    assert tuple(P[11 * 5 + 7]) == (140.0, 100.0, 0.0)  # row 5, col 7


def test_light_on_dark_and_markers():
    g = target_from_dict(_grid(polarity="light-on-dark", markers=[{"id": 5, "radius_mm": 3.0},
                                                                  {"id": 0, "radius_mm": 1.0}]), "t.yaml")
    assert g.polarity == "light-on-dark"
    assert g.markers == ((0, 1.0), (5, 3.0))
    truth = np.full(12, 2.0)
    truth[0], truth[5] = 1.0, 3.0
    assert np.array_equal(g.radii(), truth)


def test_grid_as_dict_round_trips():
    d = _grid(name="x", markers=[{"id": 2, "radius_mm": 3.0}])
    g = target_from_dict(d, "t.yaml")
    assert target_from_dict(g.as_dict(), "t.yaml") == g


# ---------------------------------------------------------------------------- 3-D targets


def test_cube3_faces_written_out_from_geometry():
    """cube3_8x8.yaml: the three faces of a 140 mm cube. Grid point (row i, col j) lies, by
    the geometry its comments state, at right (140, 10+15j, 115−15i), front (127−15j, 140,
    115−15i), top (10+15j, 127−15i, 140); outward normals +x, +y, +z; ids face by face."""
    t = _load("cube3_8x8.yaml")
    assert isinstance(t, MultiGrid) and is_3d(t) and t.one_sided
    i, j = np.divmod(np.arange(64), 8)
    right = np.stack([np.full(64, 140.0), 10 + 15.0 * j, 115 - 15.0 * i], 1)
    front = np.stack([127 - 15.0 * j, np.full(64, 140.0), 115 - 15.0 * i], 1)
    top = np.stack([10 + 15.0 * j, 127 - 15.0 * i, np.full(64, 140.0)], 1)
    assert t.n_points == 192
    assert np.array_equal(t.object_points(), np.concatenate([right, front, top]))  # _snap: exact
    assert np.array_equal(t.ids(), np.arange(192))
    assert np.array_equal(t.face_of(), np.repeat([0, 1, 2], 64))
    normals = np.repeat(np.eye(3), 64, axis=0)
    assert np.array_equal(t.normals(), normals)
    assert not np.signbit(t.normals()).any()  # no −0.0 (they would change artefact bytes)
    assert [f.first_id for f in t.faces] == [0, 64, 128]
    assert t.dot_radius_mm == 4.0 and t.polarity == "dark-on-light"


def test_cube2_faces():
    t = _load("cube2_8x8.yaml")
    i, j = np.divmod(np.arange(64), 8)
    front = np.stack([127 - 15.0 * j, np.full(64, 140.0), 125 - 15.0 * i], 1)
    assert t.n_points == 128
    assert np.array_equal(t.object_points()[64:], front)
    assert np.array_equal(t.normals()[64:], np.tile([0.0, 1.0, 0.0], (64, 1)))


def _face_cfg(**placement):
    return {"type": "multi-grid", "dot_radius_mm": 1.0,
            "faces": [{"name": "a", "grid": {"type": "symmetric-circle-grid", "rows": 2, "cols": 3, "spacing_mm": 5.0},
                       "rotation_deg": [0, 0, 0], "translation_mm": [0, 0, 0]},
                      {"name": "b", "grid": {"type": "asymmetric-circle-grid", "rows": 3, "cols": 2, "spacing_mm": 4.0},
                       **placement}]}


def test_multigrid_rvec_and_euler_faces_against_scipy():
    """A face placed by X = M·x + t, M from scipy (eq 1 = intrinsic ZYX with (κ, φ, ω), and
    Rodrigues for rvec); normal −M·ẑ; ids continue after the first face's 6 points."""
    ang = [30.0, -20.0, 75.0]
    t = [1.0, 2.0, 50.0]
    x = np.array([[0, 0, 0], [8, 0, 0], [4, 4, 0], [12, 4, 0], [0, 8, 0], [8, 8, 0]], float)
    M = Rotation.from_euler("ZYX", ang[::-1], degrees=True).as_matrix()
    g = target_from_dict(_face_cfg(rotation_deg=ang, translation_mm=t), "t.yaml")
    assert np.allclose(g.object_points()[6:], x @ M.T + t, atol=1e-12)
    assert np.allclose(g.normals()[6:], -M[:, 2], atol=1e-15)
    assert np.array_equal(g.ids(), np.arange(12))
    rv = [0.3, -0.5, 1.1]
    M = Rotation.from_rotvec(rv).as_matrix()
    g = target_from_dict(_face_cfg(rvec=rv, translation_mm=t), "t.yaml")
    assert np.allclose(g.object_points()[6:], x @ M.T + t, atol=1e-12)
    assert np.allclose(g.normals()[6:], -M[:, 2], atol=1e-15)
    assert np.allclose(np.linalg.norm(g.normals(), axis=1), 1.0, atol=1e-15)


def _cube_points():
    """Six dots on each of two faces of a box: non-coplanar, ids deliberately not 0…N−1."""
    pts = []
    for k in range(6):
        pts.append({"id": 100 + k, "xyz": [10.0 * (k % 3), 0.0, 10.0 * (k // 3)], "normal": [0, -2, 0]})
        pts.append({"id": 7 + k, "xyz": [0.0, 10.0 * (k % 3) + 5, 10.0 * (k // 3)], "normal": [-1, 0, 0]})
    return {"type": "points-3d", "dot_radius_mm": 2.0, "polarity": "light-on-dark", "points": pts}


def test_points_3d():
    d = _cube_points()
    t = target_from_dict(d, "t.yaml")
    assert isinstance(t, PointTarget) and is_3d(t) and t.one_sided and t.polarity == "light-on-dark"
    assert np.array_equal(t.ids(), [p["id"] for p in d["points"]])
    assert np.array_equal(t.object_points(), [p["xyz"] for p in d["points"]])
    # normals are normalised: (0, −2, 0) → (0, −1, 0)
    assert np.array_equal(t.normals(), [[0, -1, 0] if p["normal"][1] else [-1, 0, 0] for p in d["points"]])
    # as_dict → parse again gives the same points
    t2 = target_from_dict(t.as_dict(), "t.yaml")
    assert np.array_equal(t2.object_points(), t.object_points()) and np.array_equal(t2.ids(), t.ids())
    # the accessors return copies: the target cannot be changed through them
    t.object_points()[0, 0] = 1e9
    assert t.object_points()[0, 0] == 0.0


# ------------------------------------------------------------------------- symmetries


@pytest.mark.parametrize("rows,cols,asym,mirrors,n", [
    (3, 3, False, True, 8),    # square: the whole dihedral group D4
    (3, 3, False, False, 4),   # rotations by 0, 90, 180, 270
    (2, 3, False, True, 4),    # rectangle: identity, 180°, two mirrors
    (2, 3, False, False, 2),
    (11, 4, True, True, 2),    # OpenCV's 4×11 board: only the mirror about the middle row
    (11, 4, True, False, 1),   # no rotation (an odd number of rows breaks the 180° turn)
    (4, 4, True, True, 2),     # even rows: 180° maps even rows onto odd ones
])
def test_planar_symmetries_count(rows, cols, asym, mirrors, n):
    g = CircleGrid("asymmetric-circle-grid" if asym else "symmetric-circle-grid", rows, cols, 10.0, 1.0)
    perms = planar_symmetries(g.object_points(), mirrors=mirrors)
    assert len(perms) == n
    assert np.array_equal(perms[0], np.arange(g.n_points))
    assert len({tuple(p) for p in perms}) == n  # all different permutations


def test_planar_symmetries_are_the_geometric_maps():
    """Every σ satisfies points[σ[k]] = M·(points[k] − c) + c for one of the 8 maps M; for the
    square 3×3, the 90° turn sends the corner 0 to a corner and keeps the centre 4 fixed."""
    g = CircleGrid("symmetric-circle-grid", 3, 3, 10.0, 1.0)
    P = g.object_points()[:, :2]
    c = P.mean(axis=0)
    maps = [np.array(m, float) for m in ([[1, 0], [0, 1]], [[-1, 0], [0, -1]], [[0, 1], [-1, 0]], [[0, -1], [1, 0]],
                                         [[1, 0], [0, -1]], [[-1, 0], [0, 1]], [[0, 1], [1, 0]], [[0, -1], [-1, 0]])]
    found = set()
    for s in planar_symmetries(P):
        hits = [k for k, M in enumerate(maps) if np.allclose(P[s], (P - c) @ M.T + c, atol=1e-9)]
        assert len(hits) == 1
        found.add(hits[0])
        assert s[4] == 4 and s[0] in (0, 2, 6, 8)
    assert found == set(range(8))


def test_planar_symmetries_none_for_a_generic_set():
    rng = np.random.default_rng(3)
    assert len(planar_symmetries(rng.uniform(0, 100, (20, 2)))) == 1


# ------------------------------------------------------------------ config parsing errors


def _err(d):
    with pytest.raises(InputError) as e:
        target_from_dict(d, "bad.yaml")
    assert e.value.path == "bad.yaml"
    return e.value.message


@pytest.mark.parametrize("change,key", [
    ({"type": "checkerboard"}, "type"),
    ({"rows": 1}, "rows"),
    ({"cols": 2.5}, "cols"),
    ({"rows": True}, "rows"),
    ({"spacing_mm": -1.0}, "spacing_mm"),
    ({"spacing_mm": float("nan")}, "spacing_mm"),
    ({"dot_radius_mm": "2"}, "dot_radius_mm"),
    ({"dot_radius_mm": 5.0}, "dot_radius_mm"),          # 2r ≥ pitch: dots overlap
    ({"polarity": "dark"}, "polarity"),
    ({"colour": "red"}, "colour"),                     # unknown key
    ({"markers": []}, "markers"),
    ({"markers": [{"id": 12, "radius_mm": 3.0}]}, "markers[0].id"),
    ({"markers": [{"id": 1, "radius_mm": 2.2}]}, "markers[0].radius_mm"),   # too close to 2.0
    ({"markers": [{"id": 1, "radius_mm": 3.0}, {"id": 1, "radius_mm": 3.0}]}, "markers[1].id"),
    ({"markers": [{"id": 1}]}, "markers[0].radius_mm"),
    ({"markers": [{"id": 1, "radius_mm": 3.0, "x": 1}]}, "markers[0].x"),
])
def test_grid_errors_name_the_key(change, key):
    d = _grid()
    d.update(change)
    msg = _err(d)
    assert msg.startswith(key) or f"'{key}'" in msg, msg


def test_markers_that_overlap_each_other_are_refused():
    # two neighbouring markers of 5.5 mm at 10 mm pitch: each clears a 2 mm dot, not each other
    d = _grid(dot_radius_mm=1.0, markers=[{"id": 0, "radius_mm": 5.5}, {"id": 1, "radius_mm": 5.5}])
    msg = _err(d)
    assert "ids 0 and 1" in msg


def test_not_a_mapping():
    assert "mapping" in _err([1, 2])


@pytest.mark.parametrize("edit,key", [
    (lambda d: d["points"][3].pop("normal"), "points[3].normal"),
    (lambda d: d["points"][2].update(id=d["points"][0]["id"]), "points[2].id"),
    (lambda d: d["points"][1].update(id=-1), "points[1].id"),
    (lambda d: d["points"][4].update(xyz=[1, 2]), "points[4].xyz"),
    (lambda d: d["points"][4].update(xyz=[1, 2, float("inf")]), "points[4].xyz[2]"),
    (lambda d: d["points"][5].update(normal=[0, 0, 0]), "points[5].normal"),
    (lambda d: d["points"][0].update(extra=1), "points[0].extra"),
    (lambda d: d.update(points=d["points"][:5]), "points"),                    # fewer than 6
    (lambda d: d.update(points=[{**p, "xyz": [p["xyz"][0], p["xyz"][1], 0.0]} for p in d["points"]]), "points"),
    (lambda d: d["points"][1].update(xyz=[0.0, 1.0, 0.0]), "points"),            # 1 mm from id 100: overlap
    (lambda d: d.update(dot_radius_mm=0), "dot_radius_mm"),
    (lambda d: d.update(polarity="x"), "polarity"),
])
def test_points_3d_errors_name_the_key(edit, key):
    d = copy.deepcopy(_cube_points())
    edit(d)
    msg = _err(d)
    assert msg.startswith(key) or f"'{key}'" in msg, msg


def test_points_3d_coplanar_and_overlap_messages():
    d = _cube_points()
    d["points"] = [{**p, "xyz": [p["xyz"][0], p["xyz"][1], 0.0]} for p in d["points"]]
    assert "coplanar" in _err(d)
    d = _cube_points()
    d["points"][1]["xyz"] = [0.0, 1.0, 0.0]   # id 7 at 1 mm from id 100 (radius 2 mm)
    msg = _err(d)
    assert "id 100" in msg and "id 7" in msg and "overlap" in msg


@pytest.mark.parametrize("edit,key", [
    (lambda f: f.pop("translation_mm"), "faces[1].translation_mm"),
    (lambda f: f.update(rvec=[0, 0, 0]), "faces[1]"),          # both rotation_deg and rvec
    (lambda f: f.pop("rotation_deg"), "faces[1]"),             # neither
    (lambda f: f.update(rotation_deg=[0, 0]), "faces[1].rotation_deg"),
    (lambda f: f["grid"].update(rows=0), "faces[1].grid.rows"),
    (lambda f: f["grid"].update(dot_radius_mm=1.0), "faces[1].grid.dot_radius_mm"),  # not a face-grid key
    (lambda f: f["grid"].update(type="x"), "faces[1].grid.type"),
    (lambda f: f.update(name="a"), "faces[1].name"),           # duplicate
    (lambda f: f.update(colour=1), "faces[1].colour"),
    (lambda f: f.update(grid=3), "faces[1].grid"),
])
def test_multigrid_errors_name_the_key(edit, key):
    d = _face_cfg(rotation_deg=[90, 0, 0], translation_mm=[0, 0, 30])
    edit(d["faces"][1])
    msg = _err(d)
    assert msg.startswith(key) or f"'{key}'" in msg, msg


def test_multigrid_overlapping_faces_are_refused():
    d = _face_cfg(rotation_deg=[90, 0, 0], translation_mm=[0, 0, 0.5])   # face b through face a's dots
    msg = _err(d)
    assert msg.startswith("faces") and "overlap" in msg and "face 'a'" in msg
