"""``heikkila report``: figures and a one-page report.md for a run directory.

* :mod:`.run` — the artefacts of a run directory (and of a batch's camera directories);
* :mod:`.data` — the numbers behind each figure (numpy only, tested against truth);
* :mod:`.plots` — thin matplotlib drawing of them;
* :mod:`.build` — the report's sections: which figures, captions and key numbers;
* :mod:`.markdown` — report.md and a batch's index.
"""
