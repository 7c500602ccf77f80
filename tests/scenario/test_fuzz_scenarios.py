"""Seeded mutations of every shipped scenario file through the scenario reader (issue 26).

Each case writes a mutated copy of a shipped scenario (scenarios/*.toml) and loads it with
``load_scenario``: byte flips, truncation at a line end, a duplicated or removed key line, a number
replaced by a huge / tiny / non-finite / 5000-digit one, deep nesting of arrays and inline tables,
a UTF-8 BOM, a NUL, a value of another type, a garbage line. Asserted over all cases: 0 exceptions
other than ScenarioError (no traceback), 0 hangs (a per-case alarm of HANG_S), every refusal one
line per problem (``exc.problems``), each short (< 1000 characters: no 1 MB value echoed), naming
the file. The counts (accepted / refused per mutation) are printed (``pytest -s``) and part of the
assertion message.

Default tier: CASES_PER_SCENARIO cases per shipped scenario (1000 cases, about 15 s); ``-m slow``: 10 times as many.
"""

from __future__ import annotations

import collections
import random
import re
import signal
import time
from pathlib import Path

import pytest

from fobiped_fmu.errors import ScenarioError
from fobiped_fmu.scenario.file import load_scenario, scenarios_dir

SHIPPED = sorted(scenarios_dir().glob("*.toml"))
CASES_PER_SCENARIO = 100
HANG_S = 10.0   # a case that takes this long is a hang (a load takes milliseconds)

NUMBER = re.compile(rb"(?<![\w.])-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?(?![\w.])")
KEY_LINE = re.compile(rb"^[A-Za-z_][\w]* *=.*$", re.M)
VALUE = re.compile(rb"^([A-Za-z_][\w]* *= *)(.+)$", re.M)
HUGE = [b"1e300", b"-1e308", b"1e-300", b"0", b"-0.0", b"nan", b"inf", b"-inf", b"1" * 5000, b"9" * 200,
        b"123456789012345678901234567890", b"1e999", b"-1"]
TYPES = [b'"text"', b"true", b"[]", b"[1, 2, 3]", b"{}", b'{ a = 1 }', b"1979-05-27T07:32:00Z", b"0.5", b"7",
         b'"' + b"x" * 20000 + b'"', b'["a", "b"]']


class Hang(Exception):
    pass


def _on_alarm(signum, frame):
    raise Hang()


def mutate(data: bytes, rng: random.Random) -> tuple[str, bytes]:
    """One seeded mutation of the bytes of a scenario file: (kind, mutated bytes)."""
    kind = rng.choice(("flip", "truncate", "duplicate", "remove", "number", "nest", "bom", "nul", "type",
                       "garbage"))
    if kind == "flip":
        b = bytearray(data)
        for _ in range(rng.randint(1, 4)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return kind, bytes(b)
    if kind == "truncate":
        ends = [m.end() for m in re.finditer(rb"\n", data)]
        return kind, data[:rng.choice(ends[:-1] or [0])]
    lines = [m for m in KEY_LINE.finditer(data)]
    if kind in ("duplicate", "remove") and lines:
        m = rng.choice(lines)
        if kind == "duplicate":
            return kind, data[:m.end()] + b"\n" + m.group() + data[m.end():]
        return kind, data[:m.start()] + data[m.end():]
    if kind == "number":
        nums = list(NUMBER.finditer(data))
        if nums:
            m = rng.choice(nums)
            return kind, data[:m.start()] + rng.choice(HUGE) + data[m.end():]
    if kind == "nest":
        values = list(VALUE.finditer(data))
        if values:
            m = rng.choice(values)
            depth = rng.choice((20, 33, 900, 5000, 50_000))
            deep = (b"[" * depth + b"1" + b"]" * depth) if rng.random() < 0.5 else \
                (b"{a = " * depth + b"1" + b"}" * depth)
            return kind, data[:m.start(2)] + deep + data[m.end(2):]
    if kind == "bom":
        return kind, rng.choice((b"\xef\xbb\xbf", b"\xff\xfe", b"\xfe\xff")) + data
    if kind == "nul":
        i = rng.randrange(len(data))
        return kind, data[:i] + b"\x00" + data[i:]
    if kind == "type":
        values = list(VALUE.finditer(data))
        if values:
            m = rng.choice(values)
            return kind, data[:m.start(2)] + rng.choice(TYPES) + data[m.end(2):]
    # garbage: a random line of printable bytes and brackets at a line start
    ends = [0] + [m.end() for m in re.finditer(rb"\n", data)]
    i = rng.choice(ends)
    junk = bytes(rng.choice(b"[]{}=\"'#.,abcxyz0123456789 \t") for _ in range(rng.randint(1, 40)))
    return "garbage", data[:i] + junk + b"\n" + data[i:]


def fuzz(tmp_path: Path, per_scenario: int, seed: int) -> dict:
    """Run the mutations; returns {"counts": {kind: Counter(accepted/refused)}, "bad": [...], "slowest": s}."""
    counts: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    bad: list[str] = []
    slowest = 0.0
    old = signal.signal(signal.SIGALRM, _on_alarm)
    try:
        for si, src in enumerate(SHIPPED):
            data = src.read_bytes()
            rng = random.Random(seed * 1000 + si)
            for case in range(per_scenario):
                kind, mutated = mutate(data, rng)
                f = tmp_path / src.name    # the same name: the messages name the file
                f.write_bytes(mutated)
                t0 = time.perf_counter()
                signal.setitimer(signal.ITIMER_REAL, HANG_S)
                try:
                    load_scenario(f)
                    counts[kind]["accepted"] += 1
                except ScenarioError as exc:
                    counts[kind]["refused"] += 1
                    problems = getattr(exc, "problems", None) or [str(exc)]
                    for p in problems:
                        if "\n" in p or len(p) >= 1000 or not p.startswith((src.name, str(f))):
                            bad.append(f"{src.name} case {case} ({kind}): refusal not one short line naming "
                                       f"the file: {p[:300]!r}")
                except Hang:
                    bad.append(f"{src.name} case {case} ({kind}): no answer in {HANG_S} s")
                except Exception as exc:   # noqa: BLE001 - what the test counts: a traceback
                    bad.append(f"{src.name} case {case} ({kind}): {type(exc).__name__}: {str(exc)[:300]}")
                finally:
                    signal.setitimer(signal.ITIMER_REAL, 0)
                slowest = max(slowest, time.perf_counter() - t0)
    finally:
        signal.signal(signal.SIGALRM, old)
    return {"counts": counts, "bad": bad, "slowest": slowest}


def _report(r: dict) -> str:
    acc = sum(c["accepted"] for c in r["counts"].values())
    ref = sum(c["refused"] for c in r["counts"].values())
    per = ", ".join(f"{k} {c['accepted']}/{c['refused']}" for k, c in sorted(r["counts"].items()))
    return (f"{acc + ref} mutated scenarios: {acc} accepted, {ref} refused, {len(r['bad'])} bad; "
            f"per mutation accepted/refused: {per}; slowest load {r['slowest']:.2f} s")


def _check(tmp_path, per_scenario, seed):
    r = fuzz(tmp_path, per_scenario, seed)
    text = _report(r)
    print(text)
    assert not r["bad"], text + "\n" + "\n".join(r["bad"][:20])
    total = {k: sum(c[k] for c in r["counts"].values()) for k in ("accepted", "refused")}
    # the mutations reach both sides (a fuzz that only refuses, or only accepts, tests little)
    assert total["refused"] > total["accepted"] > 0, text


def test_mutated_shipped_scenarios_never_trace_back_or_hang(tmp_path):
    _check(tmp_path, CASES_PER_SCENARIO, seed=26)


@pytest.mark.slow
def test_mutated_shipped_scenarios_never_trace_back_or_hang_many(tmp_path):
    _check(tmp_path, 10 * CASES_PER_SCENARIO, seed=2026)
