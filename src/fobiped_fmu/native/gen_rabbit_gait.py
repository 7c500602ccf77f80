"""Write c/kernels/rabbit_gait_default.c: the packaged RABBIT gait (gait/data/rabbit_gait.json) as a C table.

    python -m fobiped_fmu.native.gen_rabbit_gait            # (re)write the file
    python -m fobiped_fmu.native.gen_rabbit_gait --check    # exit 1 when the file is not current

The numbers are the doubles ``json.load`` gives (gait.rabbit.load_rabbit_gait), each printed with
``repr`` (the shortest digits that read back to the same double; a C compiler rounds the literal
correctly), so the native kernel runs on the same bits as the Python core. The table's layout is
c/include/fob_rabbit_gait.h.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from importlib.resources import files
from pathlib import Path

C_FILE = Path(__file__).resolve().parent / "c" / "kernels" / "rabbit_gait_default.c"
SOURCE = "gait/data/rabbit_gait.json"


def _num(x: float) -> str:
    r = repr(float(x))
    if r in ("nan", "inf", "-inf"):
        raise ValueError(f"rabbit gait data: non-finite number {r}")
    return r


def render() -> str:
    """The text of rabbit_gait_default.c for the packaged gait file."""
    from fobiped_fmu.blocks.gait import rabbit

    raw = (files(rabbit.__package__) / "data" / rabbit.DEFAULT_GAIT_FILE).read_bytes()
    g = rabbit.load_rabbit_gait()
    if g.alpha.shape != (rabbit.DEGREE + 1, 4) or g.q_plus.shape != (5,) or g.qdot_plus.shape != (5,):
        raise ValueError("rabbit gait data: shapes differ from fob_rabbit_gait.h (alpha 6 x 4, q_plus 5, qdot_plus 5)")
    rows = ",\n".join("        {" + ", ".join(_num(v) for v in row) + "}" for row in g.alpha.tolist())
    vec = lambda v: "{" + ", ".join(_num(x) for x in v.tolist()) + "}"  # noqa: E731
    return (
        "/* fob-deps: */\n"
        f"/* rabbit_gait_default.c -- the packaged RABBIT gait ({SOURCE}) as a C table (fob_rabbit_gait.h).\n"
        " * Written by `python -m fobiped_fmu.native.gen_rabbit_gait`; do not edit. */\n"
        '#include "fob_rabbit_gait.h"\n'
        "\n"
        "const fob_rabbit_gait_data fob_rabbit_gait_default = {\n"
        f'    "{SOURCE}",\n'
        f'    "{hashlib.sha256(raw).hexdigest()}",\n'
        "    {\n"
        f"{rows}\n"
        "    },\n"
        f"    {_num(g.theta_plus)}, {_num(g.theta_minus)},\n"
        f"    {vec(g.q_plus)},\n"
        f"    {vec(g.qdot_plus)},\n"
        "};\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 when the file is not current")
    args = ap.parse_args(argv)
    text = render()
    current = C_FILE.read_text("utf-8") if C_FILE.is_file() else None
    if args.check:
        if current != text:
            print(f"{C_FILE.name} is not current: run python -m fobiped_fmu.native.gen_rabbit_gait")
            return 1
        print(f"{C_FILE.name} is current")
        return 0
    if current != text:
        C_FILE.write_text(text, "utf-8")
        print(f"wrote {C_FILE.name}")
    else:
        print(f"{C_FILE.name} unchanged")
    return 0


if __name__ == "__main__":
    sys.exit(main())
