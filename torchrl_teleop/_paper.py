"""The paper's numbers, typed from its text: the one place the scripts that put ours beside
the paper's read them (``recipes/evaluate_robustness.py``, ``recipes/paper/plot_grid.py``,
``recipes/paper/results_table.py``, ``recipes/paper/plot_curves.py``)."""

from __future__ import annotations

#: Fig. 5 (constant delay 6) as the paper describes it: BSAC 0.95 (Tables III-X), SACAS
#: about 0.5, Mapping fails to learn, delay-free SAC the ceiling (no number given).
FIG5_SUCCESS = {"bsac": "0.95", "sacas": "~0.5", "mapping": "~0 (fails to learn)", "sac": "ceiling (not given)"}
#: BSAC's success rate at constant delay 6 (Fig. 5, Tables III-X), the line of a learning curve.
BSAC_SUCCESS = 0.95

#: The paper's reading of Fig. 5 (its text gives no numbers per cell).
FIG5_READING = {
    "bsac": "near delay-free, best in every scenario; small drop under random delay",
    "sacas": "~0.5 under constant delay; degrades with random delay",
    "mapping": "fails to learn in every scenario",
    "sac": "the ceiling",
}

#: Tables III-X of the paper, typed from the text: table -> parameter label -> (success rate,
#: average steps "mean±std" or None where the table gives none). All with BSAC trained
#: under a constant delay of 6 and transferred directly.
ROBUSTNESS = {
    "III": {"60": (0.95, None), "30": (0.75, None), "45": (0.89, None), "75": (0.92, None), "90": (0.94, None)},
    "IV": {
        "joint 1, T1=5": (0.94, "120.48±39.66"),
        "joint 1, T1=10": (0.75, "147.49±64.63"),
        "joint 1, T1=15": (0.65, "166.25±67.55"),
        "joint 2, T1=5": (0.95, "129.9±35.76"),
        "joint 2, T1=10": (0.89, "168.36±47.44"),
        "joint 2, T1=15": (0.45, "212.08±55.14"),
        "joint 3, T1=5": (1.0, "121.48±22.6"),
        "joint 3, T1=10": (0.97, "131.92±33.23"),
        "joint 3, T1=15": (0.98, "139.46±30.19"),
        "joints 1,2,3, T1=5": (0.98, "141.34±30.22"),
        "joints 1,2,3, T1=10": (0.91, "181.53±41.19"),
        "joints 1,2,3, T1=15": (0.18, "247.31±15.97"),
    },
    "V": {"0.2": (0.94, "135.53±39.16"), "0.5": (0.88, "188.05±42.38"), "0.8": (0.08, "249.36±14.83")},
    "VI": {
        "0": (0.95, "126.89±37.4"),
        "0.005": (0.91, "129.37±47.09"),
        "0.01": (0.88, "136.14±53.59"),
        "0.015": (0.84, "153.16±54.64"),
        "0.02": (0.68, "171.15±63.61"),
        "0.025": (0.62, "178.18±68.43"),
    },
    "VII": {"0.2": (0.94, "129.07±33.79"), "0.5": (0.92, "136.71±34.49"), "0.8": (0.87, "143.98±51.21"),
            "1.0": (0.0, "250.0±0.0")},
    "VIII": {"5": (0.94, "128.17±39.96"), "10": (0.89, "146.46±47.73"), "15": (0.81, "162.48±54.06"),
             "20": (0.0, "250.0±0.0")},
    "IX": {
        "0": (0.95, "126.89±37.4"),
        "0.1": (0.94, "127.42±34.9"),
        "0.2": (0.91, "130.01±38.71"),
        "0.3": (0.91, "137.61±34.37"),
        "0.4": (0.88, "148.61±38.76"),
        "0.5": (0.85, "160.11±39.49"),
    },
    "X": {"2": (0.95, "125.39±38.43"), "4": (0.92, "135.47±37.21"), "6": (0.91, "147.03±41.76")},
}
