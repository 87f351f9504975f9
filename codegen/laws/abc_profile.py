"""The ABC's own profile sections ([gains], [bounds], [initial], [fuzzy]): their schema, the rules
that tie them to each other and to the thruster (the paper's Remark 7), and their values for the
law and for the tests.  codegen/profile.py checks a profile's sections against the SECTIONS of the
law it flies (and of any bundled law whose section it carries) and runs that law's check_profile:
the profile schema knows none of these sections ([extensions], the ABC's switches that the PID's
feed-forward shares, is still there).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from codegen.law import LawError

#: the sections, in codegen/profile.py's schema kinds
SECTIONS = {
    "gains": {"lambda": "pos", "gamma": "pos", "kappa": "pos", "epsilon": "pos"},
    "bounds": {"omega1": "pos", "omega2": "pos"},
    "initial": {"theta_us": "num", "d_m_us": "nonneg"},
    "fuzzy": {"inputs": "list_str", "sets": "pos_int", "centres": "matrix", "widths": "list_pos"},
}
FUZZY_INPUTS = ("e", "de")     # the tracking error and its rate (the law's names for them)
MAX_RULES = 64


@dataclass(frozen=True)
class Settings:
    """The ABC's values of a profile (lengths in the profile's units, commands in µs)."""

    lam: float
    gamma: float
    kappa: float
    epsilon: float
    omega1: float
    omega2: float
    theta0_us: float
    d_m0_us: float
    inputs: tuple
    sets: int
    centres: tuple
    widths: tuple

    @property
    def n_rules(self) -> int:
        return self.sets ** len(self.inputs)


def settings(p) -> Settings:
    """The ABC's sections of profile `p` (raw, validated by check_profile when `p` was loaded)."""
    r = p.raw
    g, b, i, f = r["gains"], r["bounds"], r["initial"], r["fuzzy"]
    return Settings(float(g["lambda"]), float(g["gamma"]), float(g["kappa"]), float(g["epsilon"]),
                    float(b["omega1"]), float(b["omega2"]), float(i["theta_us"]), float(i["d_m_us"]),
                    tuple(f["inputs"]), int(f["sets"]), tuple(tuple(float(x) for x in row) for row in f["centres"]),
                    tuple(float(x) for x in f["widths"]))


def omega_limit(thruster: dict) -> float:
    """min(u_cr - u_r, u_l - u_cl): the largest omega1 + omega2 (Remark 7)."""
    u_l, u_r = thruster["deadzone_us"]
    u_cl, u_cr = thruster["saturation_us"]
    return min(u_cr - u_r, u_l - u_cl)


def check_profile(data: dict) -> None:
    """The rules across the ABC's keys (their types are checked against SECTIONS first): one LawError
    naming the key and the fix."""
    b, fz = data["bounds"], data["fuzzy"]
    lim = omega_limit(data["thruster"])
    if b["omega1"] + b["omega2"] > lim + 1e-12:
        raise LawError(f"[bounds] omega1 + omega2 = {b['omega1'] + b['omega2']:g} µs exceeds min(u_cr - u_r, "
                       f"u_l - u_cl) = {lim:g} µs (Remark 7); lower omega1 or omega2")
    if data["initial"]["d_m_us"] > b["omega2"]:
        raise LawError(f"[initial] d_m_us must be <= [bounds] omega2 = {b['omega2']:g}")
    for name in fz["inputs"]:
        if name not in FUZZY_INPUTS:
            raise LawError(f"[fuzzy] inputs has {name!r}; allowed: {', '.join(FUZZY_INPUTS)}")
    n_in = len(fz["inputs"])
    if len(fz["centres"]) != n_in or len(fz["widths"]) != n_in:
        raise LawError(f"[fuzzy] centres and widths need one entry per input ({n_in})")
    for k, row in enumerate(fz["centres"]):
        if len(row) != fz["sets"]:
            raise LawError(f"[fuzzy] centres[{k}] has {len(row)} values; sets = {fz['sets']}")
        if any(b2 <= a for a, b2 in zip(row, row[1:])):
            raise LawError(f"[fuzzy] centres[{k}] must be strictly increasing")
    n_rules = fz["sets"] ** n_in
    if n_rules > MAX_RULES:
        raise LawError(f"[fuzzy] sets ** inputs = {n_rules} rules; at most {MAX_RULES} are supported")
    theta0 = data["initial"]["theta_us"]
    if abs(theta0) * math.sqrt(n_rules) > b["omega1"] + 1e-12:
        raise LawError(f"[initial] theta_us = {theta0:g} gives ||Theta-hat(0)|| > omega1; use |theta_us| <= "
                       f"{b['omega1'] / math.sqrt(n_rules):.4g}")
