"""The paper's reported numbers (the study in ../shared/paper.md), for the side-by-side table."""

from __future__ import annotations

# Normalised composite performance at H = 128, mean +- SD over 5 physical runs (Results, Fig. 2b).
TOPOLOGY_H128 = {"mh": (85.3, 4.2), "sw": (79.1, 5.1), "ring": (46.2, 7.3), "fc": (38.1, 8.9)}
ORDERING = ("mh", "sw", "ring", "fc")

PAPER = {
    "kruskal_p": "< 0.001",
    "dunn_mh_sw_p": 0.12,
    "dunn_structured_vs_others_p": "< 0.001",
    "lrt_topology_chi2": 187.4,  # chi2(3)
    "lrt_scale_chi2": 6.1,  # chi2(1), p = 0.014
    "lrt_scale_p": 0.014,
    "r2m_topology": (0.76, 0.68, 0.83),
    "r2m_scale": (0.05, 0.02, 0.09),
    "r2m_full": (0.81, 0.71, 0.88),
    "anova_eta2_topology": 0.79,  # F(3, 48) = 96.4
    "anova_f_topology": 96.4,
    "anova_eta2_scale": 0.048,  # F(2, 48) = 5.8, p = 0.006
    "anova_f_scale": 5.8,
    "slope_fc_ring_per_doubling": (0.03, 0.02),  # p = 0.12
    "breakpoint_h": (1180, 1050, 1310),
    "slope_after_per_doubling": (0.008, 0.013),  # p = 0.54
    "friedman_p": "< 0.001",
    "meta_structure_d": (1.79, 1.48, 2.10),
    "meta_scale_d": (0.41, 0.29, 0.53),
    "meta_i2": 0.84,
}
