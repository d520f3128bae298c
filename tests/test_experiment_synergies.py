"""The experiment's synergy space per category (auto) or pooled (demos), against scikit-learn's PCA."""

from types import SimpleNamespace

import numpy as np
import pytest
from sklearn.decomposition import PCA

from exograsp.experiment.errors import ExperimentError
from exograsp.experiment.run import ExperimentConfig, _synergy_space


def _data(rng):
    def demos(centre, n):
        return [SimpleNamespace(channel_q_rad=np.clip(centre + 0.1 * rng.standard_normal(9), 0, 0.9)) for _ in range(n)]
    return {"sphere": SimpleNamespace(demos=demos(0.3, 8)), "glass": SimpleNamespace(demos=demos(0.6, 10))}


def test_auto_fits_each_category_on_its_own_demonstrations_and_demos_pools_them(tmp_path):
    data = _data(np.random.default_rng(0))
    spaces, sources = _synergy_space(ExperimentConfig(categories=("sphere", "glass")), data, tmp_path)
    assert spaces["sphere"] is not spaces["glass"] and "sphere" in sources["sphere"]
    for c, cd in data.items():
        Q = np.stack([d.channel_q_rad for d in cd.demos])
        pca = PCA(3).fit(Q)
        np.testing.assert_allclose(np.abs(spaces[c].transform(Q)), np.abs(pca.transform(Q)), atol=1e-9)
    pooled, _ = _synergy_space(ExperimentConfig(categories=("sphere", "glass"), synergies="demos"), data, tmp_path)
    assert pooled["sphere"] is pooled["glass"]
    allq = np.stack([d.channel_q_rad for cd in data.values() for d in cd.demos])
    np.testing.assert_allclose(np.abs(pooled["glass"].transform(allq)), np.abs(PCA(3).fit(allq).transform(allq)),
                               atol=1e-9)
    with pytest.raises(ExperimentError, match="synergies must be"):
        _synergy_space(ExperimentConfig(synergies="pooled"), data, tmp_path)
