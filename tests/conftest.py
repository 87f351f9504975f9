"""Shared test helpers (tests/ is on sys.path through this conftest)."""
from codegen.profile import load_profile


def variant_profiles() -> dict:
    """The profiles the code-generation tests cover: 9 and 25 rules, compensation on/off, raw set-point."""
    p = load_profile()
    c5 = [-0.3, -0.15, 0.0, 0.15, 0.3]
    return {
        "paper": p,
        "rules25": p.with_changes(fuzzy={"sets": 5, "centres": [c5, c5], "widths": [0.05, 0.05]}),
        "woc": p.with_changes(thruster={"deadzone_compensation": False}),
        "step": p.with_changes(reference={"shaping": "step"}),
    }
