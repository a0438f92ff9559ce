import pytest


@pytest.fixture(scope="session")
def lift_file(tmp_path_factory):
    """Two lift demos (seeds 0, 1) written by the generator in this process."""
    from isp.sim.generate import generate

    path = tmp_path_factory.mktemp("sim") / "lift2.hdf5"
    summary = generate("lift", 2, path, workers=1, seed=0, progress=False)
    assert summary.demos == 2
    return path
