import numpy as np
import pytest

import gustctl as g


@pytest.fixture(scope="session")
def params():
    return g.xu2022()


def paper_plant(gust_ratio=1.25, width_chords=3.0, pitch_axis=0.25, profile="sine-squared", **opts):
    return g.case_plant(gust_ratio, width_chords, pitch_axis, profile, **opts)


@pytest.fixture
def rng():
    return np.random.default_rng(20221)
