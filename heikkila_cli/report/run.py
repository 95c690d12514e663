"""A run directory's artefacts, as the report reads them."""

from __future__ import annotations

import os
from dataclasses import dataclass, field

ARTEFACT_FILES = ("observations.json", "camera_lm.json", "camera.json")


@dataclass
class Run:
    """The artefacts found in a run directory (None where absent)."""

    path: str
    obs: object = None  # artefacts.Observations
    obs_corrected: object = None
    camera_lm: object = None  # artefacts.CameraArtefact
    camera: object = None
    inverse: object = None  # (InverseModel, raw mapping)
    summary: dict | None = None
    cross_validation: dict | None = None  # cross_validation.json (heikkila cross-validate)

    @property
    def final(self):
        return self.camera if self.camera is not None else self.camera_lm

    @property
    def final_name(self) -> str:
        return "camera.json" if self.camera is not None else "camera_lm.json"

    def file(self, name: str) -> str:
        return os.path.join(self.path, name)


@dataclass
class Report:
    figures: list[tuple[str, str, bytes]] = field(default_factory=list)  # (file, caption, png)
    notes: list[str] = field(default_factory=list)
    numbers: dict = field(default_factory=dict)

    def skip(self, what: str, why: str) -> None:
        self.notes.append(f"{what}: skipped — {why}.")


def _has_artefacts(d: str) -> bool:
    return any(os.path.isfile(os.path.join(d, f)) for f in ARTEFACT_FILES)


def find_runs(run_dir: str) -> list[tuple[str, str, str]]:
    """One (name, directory, output sub-directory) per camera of DIR."""
    from heikkila_cli.artefacts import load_data
    from heikkila_cli.errors import InputError

    if not os.path.exists(run_dir):
        raise InputError("no such directory", run_dir)
    if not os.path.isdir(run_dir):
        raise InputError("not a directory (expected the output directory of `heikkila run`)", run_dir)
    if _has_artefacts(run_dir):
        return [("", run_dir, "")]
    summ = os.path.join(run_dir, "summary.json")
    if os.path.isfile(summ):
        data = load_data(summ)
        cams = data.get("cameras") if isinstance(data, dict) else None
        names = [c.get("name") for c in cams or [] if isinstance(c, dict)]
        found = [(n, os.path.join(run_dir, n), n) for n in names
                 if isinstance(n, str) and n and "/" not in n and _has_artefacts(os.path.join(run_dir, n))]
        if found:
            return found
    raise InputError(f"no heikkila artefacts here (expected {', '.join(ARTEFACT_FILES)}, "
                     "or a batch run's summary.json with camera sub-directories)", run_dir)


def load_run(d: str) -> Run:
    """Load every artefact present in ``d`` (malformed ones are input errors)."""
    from heikkila_cli.artefacts import load_camera, load_data, load_observations

    run = Run(d)

    def present(name):
        return os.path.isfile(run.file(name))

    if present("observations.json"):
        run.obs = load_observations(run.file("observations.json"))
    if present("observations_corrected.json"):
        run.obs_corrected = load_observations(run.file("observations_corrected.json"))
    if present("camera_lm.json"):
        run.camera_lm = load_camera(run.file("camera_lm.json"))
    if present("camera.json"):
        run.camera = load_camera(run.file("camera.json"))
    if present("inverse.json"):
        from heikkila_cli.inverse_artefact import load_inverse

        run.inverse = load_inverse(run.file("inverse.json"))
    if present("summary.json"):
        s = load_data(run.file("summary.json"))
        run.summary = s if isinstance(s, dict) else None
    if present("cross_validation.json"):
        from heikkila_cli.artefacts import read_artefact, read_text

        p = run.file("cross_validation.json")
        run.cross_validation = read_artefact(p, "heikkila/cross-validation", read_text(p))
    return run
