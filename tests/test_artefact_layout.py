"""Schema 2 artefacts: per-view point columns, written compactly and read back exactly (to
15 significant digits); schema 1 (one mapping per point) still loads to the same data."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from heikkila_cli.artefacts import (Observations, View, dumps, failed_view, load_observations,
                                    observations_to_dict, point_records)
from heikkila_cli.errors import InputError
from heikkila_cli.model.camera import Sensor

SONY = Sensor((768, 576), (6.2031, 4.6515), 8.5, "sony")


def _obs(n=40, seed=3):
    rng = np.random.default_rng(seed)
    views = []
    for k in range(3):
        nn = rng.normal(size=(n, 3))
        views.append(View(
            name=f"v{k}", ids=rng.permutation(1000)[:n], object=rng.uniform(-100, 100, (n, 3)),
            image=rng.uniform(0, 767, (n, 2)) * 10.0 ** rng.integers(-3, 4, (n, 2)),
            normal=nn / np.linalg.norm(nn, axis=1, keepdims=True), source={"path": f"v{k}.png", "sha256": "0" * 64},
            extra={"area_px": rng.uniform(10, 100, n), "ellipse": rng.uniform(1, 5, (n, 3)),
                   "flag": np.array(["a", None] * (n // 2), dtype=object)},
            info={"n": n}))
    views[1].extra["area_px"][3] = np.nan  # a measurement that is missing
    views[2].normal = None
    views.append(failed_view("v3", "no grid found"))
    return Observations(SONY, {"type": "symmetric-circle-grid", "dot_radius_mm": 5.0}, views)


def _v1(data: dict) -> dict:
    """The same artefact in schema 1's layout: one mapping per point."""
    old = json.loads(json.dumps(data))
    old["schema_version"] = 1
    for v in old["views"]:
        v["points"] = point_records(v["points"])
    return old


def _same(a: Observations, b: Observations):
    assert [v.name for v in a.views] == [v.name for v in b.views]
    for x, y in zip(a.views, b.views):
        assert x.status == y.status and x.reason == y.reason and x.info == y.info
        np.testing.assert_array_equal(x.ids, y.ids)
        np.testing.assert_array_equal(x.object, y.object)
        np.testing.assert_array_equal(x.image, y.image)
        assert (x.normal is None) == (y.normal is None)
        if x.normal is not None:
            np.testing.assert_array_equal(x.normal, y.normal)
        assert sorted(x.extra) == sorted(y.extra)
        for k in x.extra:
            np.testing.assert_array_equal(x.extra[k], y.extra[k])


def test_columns_round_trip_to_15_digits_and_are_byte_stable(tmp_path):
    obs = _obs()
    text = dumps(observations_to_dict(obs))
    data = json.loads(text)
    assert data["schema_version"] == 2
    cols = data["views"][0]["points"]
    assert sorted(cols) == ["area_px", "ellipse", "flag", "id", "image", "normal", "object"]
    assert len(cols["image"]) == 40 and len(cols["image"][0]) == 2
    assert data["views"][1]["points"]["area_px"][3] is None
    assert data["views"][3]["points"]["id"] == [] and data["views"][3]["reason"] == "no grid found"
    p = tmp_path / "obs.json"
    p.write_text(text)
    back = load_observations(str(p))
    for v, w in zip(obs.views, back.views):
        np.testing.assert_array_equal(v.ids, w.ids)
        for a, b in ((v.object, w.object), (v.image, w.image)):
            np.testing.assert_allclose(b, a, rtol=1e-14, atol=0)  # 15 significant digits
            assert np.array_equal(b, np.array([[float(f"{x:.15g}") for x in r] for r in a]).reshape(a.shape))
    assert dumps(observations_to_dict(obs)) == text
    # written again after loading: the same, but for normals (the reader makes them unit again)
    again = json.loads(dumps(observations_to_dict(back)))
    for v in again["views"] + data["views"]:
        v["points"].pop("normal", None)
    assert again == data


def test_schema_1_layout_still_loads(tmp_path):
    data = observations_to_dict(_obs())
    new, old = tmp_path / "new.json", tmp_path / "old.json"
    new.write_text(dumps(data))
    old.write_text(json.dumps(_v1(json.loads(new.read_text())), indent=1))
    assert isinstance(json.loads(old.read_text())["views"][0]["points"], list)
    _same(load_observations(str(new)), load_observations(str(old)))


@pytest.mark.parametrize("mutate, fragment", [
    (lambda c: c["image"].__setitem__(2, [1.0, "x"]), "views[0].points.image[2]: expected a number, got str"),
    (lambda c: c["image"].__setitem__(2, [1.0, True]), "views[0].points.image[2]: expected a number, got bool"),
    (lambda c: c["image"].__setitem__(2, [1.0]), "views[0].points.image: expected 2 numbers (row 2)"),
    (lambda c: c["object"].__setitem__(5, [1.0, 2.0, 1e300]), "views[0].points.object[5]: number out of range"),
    (lambda c: c["object"].pop(), "views[0].points.object: expected 40 rows of 3 numbers"),
    (lambda c: c["id"].__setitem__(7, c["id"][6]), "duplicate point id"),
    (lambda c: c["id"].__setitem__(7, 1.5), "views[0].points.id[7]: expected an integer"),
    (lambda c: c["id"].__setitem__(7, 2**70), "views[0].points.id[7]: out of range"),
    (lambda c: c["normal"].__setitem__(0, [0, 0, 0]), "views[0].points.normal[0]: zero vector"),
    (lambda c: c["area_px"].pop(), "views[0].points.area_px: expected a list of 40 values"),
])
def test_bad_columns_name_the_entry(tmp_path, mutate, fragment):
    data = json.loads(dumps(observations_to_dict(_obs())))
    mutate(data["views"][0]["points"])
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(data))
    with pytest.raises(InputError, match=re.escape(fragment)):
        load_observations(str(p))
