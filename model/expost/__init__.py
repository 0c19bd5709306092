"""Ex-post mixtures (paper Sec. III-B.2): fit (EM, XP / CXP datasets), condition (CXP conditioning), io (files).

`from model.expost import ...` keeps working for every public name of the three modules.
"""

from model.expost.condition import condition_gmm, marginal_mixture, select_condition_point
from model.expost.fit import (
    PAIRINGS,
    EMConfig,
    FittedGMM,
    cxp_pairs,
    fit_gmm,
    initial_gmm,
    pair_latents,
    xp_dataset,
)
from model.expost.io import FORMAT, FORMAT_VERSION, config_dict, load_mixture, save_mixture

__all__ = [
    "FORMAT", "FORMAT_VERSION", "PAIRINGS", "EMConfig", "FittedGMM", "condition_gmm", "config_dict", "cxp_pairs",
    "fit_gmm", "initial_gmm", "load_mixture", "marginal_mixture", "pair_latents", "save_mixture",
    "select_condition_point", "xp_dataset",
]
