"""Inputs the devkit evaluates but that look wrong: one warning per kind, or errors with ``strict``.

The devkit evaluates a results file with, for example, quaternions off unit norm (its rotation
normalises them) or scores above 1; so does depthlabels, with the devkit's numbers, but it says
so: one line per kind of oddity, with the count and the first sample / box. ``strict=True``
(``--strict``) turns the first of them into a :class:`~depthlabels.errors.ResultsError`.
docs/eval.md tabulates every case (input, devkit, depthlabels, strict).
"""

from __future__ import annotations

import warnings

from ..errors import ResultsError

__all__ = ["EvalInputWarning", "Oddities", "ODDITY_KINDS"]


class EvalInputWarning(UserWarning):
    """An input the devkit accepts (and depthlabels evaluates as it does) that looks like a mistake."""


#: Kind -> what the devkit (and so depthlabels) does with it, for the message.
ODDITY_KINDS: dict[str, str] = {
    "rotation_norm": "a non-unit quaternion (normalised, as the devkit's rotation does)",
    "rotation_zero": "a zero quaternion (yaw 0, as the devkit computes it)",
    "rotation_inf": "an infinite quaternion component (orientation error NaN, as in the devkit)",
    "translation_inf": "an infinite translation (evaluated as given, as the devkit does: out of range in x/y)",
    "size_inf": "an infinite size (scale error 1, as in the devkit)",
    "velocity_inf": "an infinite velocity (velocity error inf, as in the devkit)",
    "score_range": "a detection_score above 1 (ranked as given, as the devkit does)",
    "score_type": "a detection_score that is not a JSON number (converted with float(), as the devkit does)",
    "num_pts_type": "a num_pts that is not a JSON integer (converted with int(), as the devkit does)",
    "sample_token": "a box whose sample_token differs from the sample it is listed under (matched against "
                    "the ground truth of its own sample_token, as the devkit does)",
    "attribute_class": "an attribute of another class (scored as a wrong attribute, as the devkit does)",
    "boxes_object": "an empty object instead of a list of boxes (no boxes, as the devkit reads it)",
    "meta_list": "a 'meta' that is a list, not an object (kept as given, as the devkit does)",
}


class Oddities:
    """The oddities of one input, counted per kind.

    Parameters
    ----------
    source : str
        The file (or "results"), for the messages.
    strict : bool
        Raise :class:`ResultsError` at the first oddity instead of counting it.
    """

    def __init__(self, source: str, strict: bool = False) -> None:
        self.source = source
        self.strict = strict
        self.counts: dict[str, int] = {}
        self.first: dict[str, tuple[str, str]] = {}

    def note(self, kind: str, where: str, detail: str, count: int = 1) -> None:
        """Record ``count`` occurrences of ``kind``; ``where`` names the first (``sample 'x', box 3,
        field 'rotation'``), ``detail`` its value."""
        if self.strict:
            raise ResultsError(f"{where}: {ODDITY_KINDS[kind]}: {detail} (refused with --strict / strict=True)")
        if kind not in self.counts:
            self.counts[kind] = 0
            self.first[kind] = (where, detail)
        self.counts[kind] += count

    def lines(self) -> list[str]:
        """One line per kind: ``WHERE (the first): N x WHAT (this one: DETAIL)``."""
        return [f"{self.first[kind][0]}: {n} x {ODDITY_KINDS[kind]} (the first: {self.first[kind][1]})"
                for kind, n in self.counts.items()]

    def warn(self) -> None:
        """Emit each line as an :class:`EvalInputWarning`."""
        for line in self.lines():
            warnings.warn(line, EvalInputWarning, stacklevel=3)
