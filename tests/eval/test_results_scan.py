"""The compiled fast path of the results loader: numbers exactly as ``float``, the same arrays as the
general path, and every layout it does not read left to the general path."""

from __future__ import annotations

import json
import math
import random
import struct

import numpy as np
import pytest

import depthlabels.eval._results_scan as scan
from depthlabels._kernels.json_results import parse_number_kernel, powers_of_ten
from depthlabels.eval import load_results, parse_results
from tests.eval._builders import results_doc
from tests.eval.test_loaders import _many_samples_doc

_FIELDS = ("sample", "translation", "size", "rotation", "velocity", "label", "attribute", "score", "num_pts")
_POW = powers_of_ten()


def _parse(text: str):
    kind, bits, end, is_int, value = parse_number_kernel(np.frombuffer(text.encode(), dtype=np.uint8), *_POW)
    return kind, np.array([bits], dtype=np.uint64).view(np.float64)[0], end, is_int, value


def _same_float(a: float, b: float) -> bool:
    return struct.pack("<d", a) == struct.pack("<d", b)


EDGE = ["0", "-0", "0.0", "-0.0", "1", "-1", "1e10", "1E-10", "1e+5", "0.1", "0.2", "0.3", "123456789012345678",
        "2.2250738585072014e-308", "1.7976931348623157e308", "8.98846567431158e307", "0.000001", "123.456e-7",
        "9007199254740992", "9007199254740993", "1e23", "5e-324", "1e-400", "1e400", "12345678901234567890",
        "0.00000000000000000000001234567890123456789", "1.00000000000000011102230246251565404236316680908203125",
        "4.35679845e-5", "-0.7071067811865476", "0.7071067811865475"]


@pytest.mark.parametrize("text", EDGE)
def test_numbers_convert_as_float_or_are_left_to_it(text):
    kind, value, end, _, _ = _parse(text)
    assert end == len(text) and kind in (1, 2)
    if kind == 1:  # converted here: bit for bit what float() gives
        assert _same_float(value, float(text)), (text, value, float(text))


def _random_numbers(n: int, seed: int) -> list[str]:
    rng = random.Random(seed)
    out = []
    while len(out) < n:
        r = rng.random()
        if r < 0.3:
            out.append(repr(rng.uniform(-1000, 1000)))
        elif r < 0.5:  # any float64 bit pattern
            x = struct.unpack("<d", struct.pack("<Q", rng.getrandbits(64)))[0]
            if math.isfinite(x):
                out.append(repr(x))
        elif r < 0.7:  # float32 values, as a float32 network writes them
            out.append(repr(float(np.float32(rng.uniform(-100, 100)))))
        elif r < 0.85:  # up to 19 digits, any exponent
            out.append(f"{rng.randint(1, 10 ** rng.randint(1, 19))}e{rng.randint(-330, 310)}")
        else:  # fixed point, up to 19 digits
            digits = str(rng.randint(0, 10 ** rng.randint(1, 19)))
            cut = rng.randint(0, len(digits))
            out.append(("-" if rng.random() < 0.5 else "") + (digits[:cut] or "0") + "." + (digits[cut:] or "0"))
    return out


def test_random_numbers_convert_bit_for_bit_as_float():
    left = 0
    for text in _random_numbers(100_000, seed=1):
        kind, value, end, _, _ = _parse(text)
        assert end == len(text), text
        if kind == 2:
            left += 1
        else:
            assert kind == 1 and _same_float(value, float(text)), (text, value, float(text))
    assert left < 2_000  # (subnormals, out of range, undecided: ~0.7 % of these)


@pytest.mark.parametrize("text", ["", "-", "+1", ".5", "1.", "1e", "1e+", "01x", "abc", "--1", "1.e5"])
def test_what_is_not_a_json_number_is_refused(text):
    kind, _, end, _, _ = _parse(text)
    assert kind == 0 or end < len(text)  # refused, or a number that stops before the rest


def test_integers_for_num_pts():
    assert _parse("42")[3:] == (True, 42) and _parse("-7")[3:] == (True, -7)
    assert not _parse("4.0")[3] and not _parse("4e1")[3] and not _parse("1234567890123456789")[3]


def _both(path, monkeypatch):
    """(fast path, general path) results of one file, asserting the fast path read it."""
    taken = []
    original = scan.scan_results

    def spy(data, max_boxes):
        out = original(data, max_boxes)
        taken.append(out is not None)
        return out

    monkeypatch.setattr(scan, "scan_results", spy)
    fast = load_results(path)
    monkeypatch.setattr(scan, "scan_results", lambda data, max_boxes: None)
    general = load_results(path)
    monkeypatch.setattr(scan, "scan_results", original)
    return fast, general, taken[0]


@pytest.mark.parametrize("dump", [{}, {"separators": (",", ":")}, {"indent": 2}, {"indent": "\t", "sort_keys": True}])
def test_the_fast_path_gives_the_general_paths_arrays(tmp_path, monkeypatch, dump):
    doc = _many_samples_doc()
    doc["meta"] = {"use_camera": True, "nested": {"a": [1, 2.5, None], "s": "x\\"}}
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc, **dump))
    (fast, fast_meta), (general, general_meta), taken = _both(path, monkeypatch)
    assert taken and fast_meta == general_meta == doc["meta"]
    assert fast.sample_tokens == general.sample_tokens and fast.token_sample is None is general.token_sample
    for field in _FIELDS:
        a, b = getattr(fast, field), getattr(general, field)
        assert a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes(), field
    plain, _ = parse_results(doc)
    assert np.array_equal(fast.translation, plain.translation)


def _edited(doc: dict, how: str) -> str:
    token = next(t for t in doc["results"] if doc["results"][t])
    box = doc["results"][token][0]
    if how == "escape":
        return json.dumps(doc).replace('"translation"', '"transl\\u0061tion"', 1)
    if how == "unknown_key":
        box["extra"] = {"deep": [1]}
    elif how == "foreign_token":
        box["sample_token"] = next(t for t in doc["results"] if t != token)
    elif how == "score_above_one":
        box["detection_score"] = 1.5
    elif how == "short_vector":
        box["velocity"] = [0.0]
    elif how == "unknown_class":
        box["detection_name"] = "tram"
    elif how == "top_level_key":
        doc["extra"] = 1
    elif how == "nan":
        box["velocity"] = [math.nan, 0.0]
    elif how == "float_num_pts":
        box["num_pts"] = 3.0
    elif how == "big_number":
        box["translation"][0] = 10 ** 30
    return json.dumps(doc)


@pytest.mark.parametrize("how", ["escape", "unknown_key", "foreign_token", "score_above_one", "short_vector",
                                 "unknown_class", "top_level_key", "nan", "float_num_pts", "big_number"])
def test_other_layouts_go_to_the_general_path(tmp_path, monkeypatch, how):
    # each is read by the general path (with its warning or error) exactly as without the fast path
    path = tmp_path / "r.json"
    path.write_text(_edited(_many_samples_doc(), how))
    scanned = scan.scan_results(path.read_bytes(), 500) is not None
    # a big integer is a plain number (converted); a score above 1 is scanned, then the loader's check
    # sends the file on (the scan reads values, the loader judges them)
    assert scanned == (how in ("big_number", "score_above_one"))
    outcomes = []
    for patched in (False, True):
        if patched:
            monkeypatch.setattr(scan, "scan_results", lambda data, max_boxes: None)
        try:
            with pytest.warns(Warning) if how in ("score_above_one", "foreign_token") else _nothing():
                boxes, meta = load_results(path)
            outcomes.append(("ok", [getattr(boxes, f).tobytes() for f in _FIELDS], meta))
        except Exception as exc:  # noqa: BLE001 - the two paths must fail alike
            outcomes.append(("error", type(exc), str(exc)))
    assert outcomes[0] == outcomes[1]


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def test_more_samples_than_guessed_are_rescanned(tmp_path, monkeypatch):
    tokens = [f"{i:04x}" for i in range(5000)]  # 5000 samples in ~60 kB: more than the first guess
    doc = results_doc(tokens, [{"s": 1, "t": (1.0, 2.0), "score": 0.5}, {"s": 7, "t": (3.0, 4.0), "score": 0.25}])
    path = tmp_path / "r.json"
    path.write_text(json.dumps(doc))
    (fast, _), (general, _), taken = _both(path, monkeypatch)
    assert taken and len(fast.sample_tokens) == 5000 == len(general.sample_tokens)
    assert fast.translation.tobytes() == general.translation.tobytes()
