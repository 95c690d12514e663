"""The steps of the procedure as library functions: typed inputs in, artefacts out.

Each step (``steps.detect``, ``steps.import_points``, ``steps.calibrate``,
``steps.cross_validate``, ``steps.correct_bias``, ``steps.fit_inverse``) takes its input
files as :class:`Source` objects (a path as given and the bytes read from it) and its options
as the dataclass of :mod:`heikkila_cli.steps.options`, and returns artefact mappings. No
argv, no printing, no file written: the commands of ``cli/`` parse, call a step, write its
artefacts through the one safe write path and print; ``run`` calls the same functions
directly (locally or on a cluster's workers) and writes what they return.

A step reads its inputs from the bytes, exactly as from a file: an artefact handed from
one step to the next goes through its serialised form, so a chain of steps in one process
gives the same bytes as the commands run one after the other.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Source:
    """An input file: the path as given (messages, input records) and its bytes."""

    path: str
    data: bytes

    @classmethod
    def read(cls, path: str) -> "Source":
        from heikkila_cli.artefacts import read_bytes

        return cls(str(path), read_bytes(path))

    @property
    def sha256(self) -> str:
        import hashlib

        return hashlib.sha256(self.data).hexdigest()

    def text(self) -> str:
        from heikkila_cli.artefacts import decode_text

        return decode_text(self.data, self.path)

    def record(self) -> dict:
        """The artefact's ``inputs`` entry for this file."""
        from heikkila_cli.artefacts import input_record

        return input_record(self.path, self.sha256)

    def load(self):
        """The file parsed as JSON or YAML (configs)."""
        from heikkila_cli.artefacts import load_data

        return load_data(self.path, self.text())

    def observations(self):
        from heikkila_cli.artefacts import observations_from_text

        text = self.text()  # the bytes are its UTF-8 (checked) unless a byte-order mark was dropped
        return observations_from_text(self.path, text, None if self.data.startswith(b"\xef\xbb\xbf") else self.data)

    def camera(self):
        from heikkila_cli.artefacts import camera_from_text

        return camera_from_text(self.path, self.text())

    def sensor(self):
        """A camera config."""
        from heikkila_cli.artefacts import sensor_from_config_file

        return sensor_from_config_file(self.path, self.text())


def records(*sources: "Source | None") -> list[dict]:
    """Input records of the sources given (standard input, ``-``, has none)."""
    return [s.record() for s in sources if s is not None and s.path != "-"]
