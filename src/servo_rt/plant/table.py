"""The defaults table (docs/plant.md is generated from it; a test keeps them equal)."""
from __future__ import annotations

import math
from dataclasses import fields

from servo_rt.plant.params import PARAM_CLASSES, HdArmParams, SpongParams, TwoMassParams


def _fmt(v: float) -> str:
    if v == int(v) and abs(v) < 1e7:
        return str(int(v))
    return f"{v:.4g}"


def defaults_table(kind: str) -> str:
    cls = PARAM_CLASSES[kind]
    inst = cls()
    lines = ["| parameter | default | unit | side | meaning | source |",
             "|---|---|---|---|---|---|"]
    for f in fields(cls):  # type: ignore[arg-type]
        md = f.metadata
        lines.append(f"| `{f.name}` | {_fmt(getattr(inst, f.name))} | {md['unit']} | "
                     f"{md['side']} | {md['doc']} | {md['source']} |")
    return "\n".join(lines)


def derived_table() -> str:
    hd, sp, tm = HdArmParams(), SpongParams(), TwoMassParams()
    hz = 1.0 / (2.0 * math.pi)
    rows = [
        ("hd_arm: link mode, motor locked, K1", hd.locked_mode * hz, "Hz"),
        ("hd_arm: free-free first mode at K1", hd.first_mode * hz, "Hz"),
        ("hd_arm: motor-side total inertia J_m + J_l/N^2", hd.J_m + hd.J_l / hd.N**2, "kg*m^2"),
        ("hd_arm: motor torque for 20000 rad/s^2 (rigid)",
         (hd.J_m + hd.J_l / hd.N**2) * 20000.0, "N*m"),
        ("two_mass: first mode sqrt(k(1/J1+1/J2))", tm.first_mode * hz, "Hz"),
        ("spong: first mode (mgl = 0)", sp.first_mode * hz, "Hz"),
        ("spong: link mode, motor locked", math.sqrt(sp.k / sp.D) * hz, "Hz"),
    ]
    lines = ["| derived quantity | value | unit |", "|---|---|---|"]
    lines += [f"| {name} | {_fmt(v)} | {u} |" for name, v, u in rows]
    return "\n".join(lines)


def all_tables() -> str:
    parts = []
    for kind in PARAM_CLASSES:
        parts.append(f"### `{kind}`\n\n{defaults_table(kind)}\n")
    parts.append(f"### Derived\n\n{derived_table()}\n")
    return "\n".join(parts)
