import os
import sys

sys.path.insert(0, os.path.dirname(__file__))


import pytest  # noqa: E402


@pytest.fixture(scope="session")
def cube_artefacts(tmp_path_factory):
    """Valid artefacts of every kind from the bundled cube point table, made once per
    session and only read: obs.json, cam.json, inv.json, cv.yaml (OpenCV export) and a
    small point table pts.csv."""
    from cli_util import REPO, run_cli

    sony = os.path.join(REPO, "configs", "cameras", "sony.yaml")
    cube = os.path.join(REPO, "sample_data", "cube", "cube_view.txt")
    d = tmp_path_factory.mktemp("cube_artefacts")
    assert run_cli("import-points", "--camera", sony, "--dot-radius", 3, cube, "-o", d / "obs.json", "-q").returncode == 0
    assert run_cli("calibrate", d / "obs.json", "-o", d / "cam.json", "-q").returncode == 0
    assert run_cli("fit-inverse", d / "cam.json", "-o", d / "inv.json", "-q").returncode == 0
    assert run_cli("export", d / "cam.json", "--format", "opencv", "-o", d / "cv.yaml").returncode == 0
    (d / "pts.csv").write_text("u,v\n100,200\n300.5,400.25\n")
    return d
