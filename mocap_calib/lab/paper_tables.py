"""The paper's published figures (Tables 1-3, S2, sensitivity) that the experiments reproduce."""

from __future__ import annotations

from mocap_calib.core.refine.parameters import (
    CostTerms,
)

__all__ = [
    'TABLE1_METHODS',
    'TABLE3_METHODS',
    'STATIC_TERMS',
    'PAPER_TABLE1',
    'PAPER_TABLE_S2',
    'PAPER_TABLE2',
    'PAPER_TABLE3',
    'PAPER_TABLE3_ANOVA',
    'PAPER_TABLE3_POSTHOC',
    'PAPER_SENSITIVITY',
]


# --------------------------------------------------------------------------------------
# the paper's figures, typed in from its text (Yuhai et al., Photonics 2024, 11, 867)

_Stat4 = tuple[float | None, float | None, float | None, float | None]

PAPER_TABLE1: dict[str, dict[str, _Stat4]] = {
    'initial': {
        'static': (0.36, 0.30, 0.03, 1.43),
        'dynamic': (2.47, 1.73, 0.00, 6.37),
        'total': (1.42, 1.02, 0.02, 3.90),
    },
    'sba': {
        'static': (0.59, 0.35, 0.10, 1.26),
        'dynamic': (0.25, 0.18, 0.00, 0.96),
        'total': (0.42, 0.27, 0.05, 1.11),
    },
    'lm': {
        'static': (0.48, 0.28, 0.03, 1.05),
        'dynamic': (0.23, 0.15, 0.00, 0.78),
        'total': (0.36, 0.22, 0.02, 0.92),
    },
    'airls': {
        'static': (0.28, 0.19, 0.00, 0.74),
        'dynamic': (0.25, 0.25, 0.00, 1.07),
        'total': (0.27, 0.22, 0.00, 0.91),
    },
}
"""Paper Table 1, (mean, SD, min, max) mm per method and error group."""

PAPER_TABLE_S2: dict[str, tuple[float, float]] = {
    'three_d_mm': (0.61, 0.40),
    'distance_mm': (0.31, 0.28),
    'angle': (0.18, 0.15),
    'static_reprojection': (0.16, 0.12),
    'wand_length_mm': (2.47, 0.25),
}
"""Paper Table S2 as quoted in section 3.2: mean error of each term before -> after AIRLS
(units as the paper prints them: mm; the paper gives the angle and reprojection errors in
mm as well)."""

PAPER_TABLE2: dict[str, tuple[float, ...]] = {
    # camera 1 before, after, camera 2 before, after, camera 3 ..., camera 4 ...
    'fx': (1232.63, 1232.42, 1270.59, 1378.36, 1278.43, 1277.18, 1223.13, 1139.12),
    'fy': (1234.91, 1240.25, 1270.71, 1371.16, 1272.48, 1280.75, 1221.88, 1149.17),
    's': (11.3, 11.6, 2.4, 5.7, -18.9, -9.8, -4.29, -7.78),
    'u0': (637.0, 598.52, 590.84, 722.38, 607.11, 620.52, 595.02, 592.75),
    'v0': (529.83, 510.28, 481.85, 389.02, 556.06, 473.49, 513.53, 578.96),
    'r11': (-0.6073, -0.6307, -0.7438, -0.7053, -0.8185, -0.8134, -0.8402, -0.8358),
    'r12': (0.7929, 0.7758, 0.664, 0.7089, 0.5744, 0.5813, 0.5216, 0.5289),
    'r13': (0.0492, 0.0166, -0.0767, 0.0056, 0.0134, 0.0218, -0.1483, -0.1474),
    'tx': (-67.74, 15.25, 51.0, -261.34, 46.77, 22.49, 79.61, 82.05),
    'ty': (79.79, 121.24, 154.34, 371.23, 46.44, 201.87, 26.59, -120.11),
    'tz': (2557.62, 2568.86, 2938.49, 3193.72, 2354.75, 2365.91, 2714.54, 2535.75),
}
"""Paper Table 2 (the authors' 4 cameras, not our simulated ones: for scale only). The
paper's Rx, Ry, Rz are read as the first row of R (a unit vector); its distortion
coefficients are in pixel units and are not comparable with OpenCV's normalised ones."""

_Cell = tuple[float, float]

PAPER_TABLE3: dict[float, dict[str, dict[str, _Cell]]] = {
    390.0: {
        'dlt': {
            'mean': (5.50, 1.80),
            'sd': (3.02, 0.56),
            'min': (0.01, 0.01),
            'max': (11.89, 2.67),
        },
        'reproj-wand': {
            'mean': (3.45, 0.15),
            'sd': (2.06, 0.15),
            'min': (0.01, 0.01),
            'max': (7.65, 0.51),
        },
        '3d-wand': {
            'mean': (1.21, 0.17),
            'sd': (1.03, 0.23),
            'min': (0.00, 0.00),
            'max': (3.88, 1.05),
        },
        'airls': {
            'mean': (0.42, 0.09),
            'sd': (0.32, 0.10),
            'min': (0.00, 0.00),
            'max': (1.48, 0.64),
        },
    },
    500.0: {
        'dlt': {
            'mean': (6.73, 1.83),
            'sd': (3.77, 0.95),
            'min': (0.36, 0.62),
            'max': (14.22, 3.27),
        },
        'reproj-wand': {
            'mean': (3.77, 0.44),
            'sd': (2.46, 0.27),
            'min': (0.01, 0.01),
            'max': (9.29, 1.14),
        },
        '3d-wand': {
            'mean': (1.74, 0.07),
            'sd': (1.43, 0.19),
            'min': (0.02, 0.05),
            'max': (5.55, 0.48),
        },
        'airls': {
            'mean': (0.46, 0.13),
            'sd': (0.43, 0.12),
            'min': (0.00, 0.00),
            'max': (1.82, 0.29),
        },
    },
}
"""Paper Table 3: wand -> method -> statistic -> (mean, SD over its 5 trials), mm."""

PAPER_TABLE3_ANOVA: dict[float, dict[str, _Cell]] = {
    390.0: {'mean': (31.98, 0.00), 'sd': (69.48, 0.00), 'min': (2.67, 0.08), 'max': (46.39, 0.00)},
    500.0: {'mean': (42.01, 0.00), 'sd': (39.76, 0.00), 'min': (1.56, 0.24), 'max': (45.65, 0.00)},
}
"""Paper Table 3's ANOVA: wand -> statistic -> (F, p)."""

_ORDERED = '(1) > (2) > (3) > (4)'
PAPER_TABLE3_POSTHOC: dict[float, dict[str, str]] = {
    L: {'mean': _ORDERED, 'sd': _ORDERED, 'min': '(1), (2), (3), (4)', 'max': _ORDERED}
    for L in (390.0, 500.0)
}
"""Paper Table 3's post-hoc (Tukey HSD) column: wand -> statistic -> order."""

PAPER_SENSITIVITY: dict[tuple[frozenset[str], bool], dict[str, _Stat4]] = {
    (frozenset({'3d', 'distance', 'angle', 'reprojection'}), True): {
        'static': (0.46, 0.26, 0.01, 1.12),
        'dynamic': (0.23, 0.16, 0.00, 0.85),
        'total': (0.23, 0.17, 0.00, 1.12),
    },
    (frozenset({'reprojection'}), True): {
        'static': (2.10, None, None, None),
        'dynamic': (0.26, None, None, None),
        'total': (0.32, None, None, None),
    },
    (frozenset({'3d'}), True): {
        'static': (2.52, None, None, None),
        'dynamic': (0.80, None, None, None),
        'total': (0.85, None, None, None),
    },
    (frozenset({'3d', 'reprojection'}), True): {
        'static': (0.66, None, None, None),
        'dynamic': (0.24, None, None, None),
        'total': (0.25, None, None, None),
    },
    (frozenset({'3d', 'distance', 'angle', 'reprojection'}), False): {
        'static': (0.18, 0.10, 0.01, 0.41),
        'total': (2.61, None, None, None),
    },
    (frozenset({'3d', 'distance', 'reprojection'}), False): {
        'static': (0.18, 0.11, None, None),
        'total': (2.60, None, None, None),
    },
    (frozenset({'distance', 'reprojection'}), False): {
        'static': (0.23, 0.16, None, None),
    },
    (frozenset({'distance', 'angle'}), False): {
        'dynamic': (2.12, 1.53, None, 5.34),
        'total': (2.07, 1.54, None, 5.34),
    },
}
"""The figures of Figure 4 (with the dynamic term) and Figure S1 (without) that section 3.1
quotes, (mean, SD, min, max) mm, None where the text gives none. The Figure S1 paragraph
is garbled in places; only unambiguous figures are typed in."""

TABLE1_METHODS: tuple[str, ...] = ('sba', 'lm', 'airls')
"""Table 1's optimisers (besides the initial rig)."""

TABLE3_METHODS: tuple[tuple[str, str, str], ...] = (
    ('dlt', '(1)', 'normalized DLT [24,25]'),
    ('reproj-wand', '(2)', 'orthogonal wand triad [10,11]: static reprojection + wand cost'),
    ('3d-wand', '(3)', '3-axis frame and wand [2,3]: 3D coordinate + wand cost'),
    ('airls', '(4)', 'proposed: comprehensive cost + AIRLS'),
)
"""Table 3's methods: (refine method, the paper's label, what it stands for)."""

STATIC_TERMS: tuple[tuple[str, CostTerms], ...] = (
    ('3d', CostTerms.THREE_D),
    ('distance', CostTerms.DISTANCE),
    ('angle', CostTerms.ANGLE),
    ('reprojection', CostTerms.STATIC_REPROJECTION),
)
"""The four static terms of the sensitivity analysis (eq. 10, 11, 12, 14)."""

_STATS = ('mean', 'sd', 'min', 'max')
