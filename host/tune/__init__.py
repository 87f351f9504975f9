"""Tuning a law's gains on plants drawn from a distribution, and verifying the result (issue 28).

core.py     the grids (bench/tune.py's and the one any law module's tunables give), the budget, the
            score, the search over candidates on a distribution's plants (host.sweep's runs)
verify.py   the tuned profile against the default one, swept on other plants of the same
            distribution (E1, E2, E4): the numbers, the figure, the report's verdict
cli.py      `abcdepth tune` (and the part of `abcdepth calibrate --tune` that tunes)
"""
