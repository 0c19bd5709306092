import pytest

from benchmarks.paper_figures import PAPER_TABLE1
from model.trajectory.config import VARIANTS, ModelConfig, get_variant


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_every_variant_round_trips_through_json(name):
    cfg = get_variant(name)
    assert ModelConfig.from_dict(cfg.to_dict()) == cfg


def test_table_rows_follow_the_paper():
    assert [r[0] for r in PAPER_TABLE1] == ["cvae_k6", "cvae_k65", "cuae_k6", "cuae_k65", "cvae_clusters",
                                            "cuae_clusters", "cxp_cvae_clusters", "cxp_cuae_clusters", "gmm_cvae",
                                            "gmm_cuae"]
    assert get_variant("cuae_k65").sampling.num_samples == 2 * 32 + 1
    gmm = get_variant("gmm_cuae")
    assert gmm.latent.dim == 64 and gmm.latent.components == 6 and gmm.train.epochs == 40 and gmm.loss.beta == 1.0
    assert get_variant("cxp_cuae_clusters").inference.cxp_components == 50
    assert get_variant("cvae_k6").train.milestones == (10, 15, 20, 25)
    tiny = get_variant("tiny")
    assert tiny.inference.method == "clusters" and tiny.inference.num_modes == 6 and tiny.sampling.method == "sigma"


def test_unknown_keys_and_variants_are_refused():
    d = get_variant("tiny").to_dict()
    d["encoder"]["depth"] = 3
    with pytest.raises(ValueError, match=r"config.encoder: unknown keys \['depth'\]"):
        ModelConfig.from_dict(d)
    with pytest.raises(KeyError, match="known"):
        get_variant("nope")
