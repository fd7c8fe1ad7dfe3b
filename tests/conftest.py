"""Shared test fixtures: a private compiled-function cache for the session."""

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    import os

    if "HYPERNO_CACHE_DIR" not in os.environ:
        os.environ["HYPERNO_CACHE_DIR"] = str(tmp_path_factory.mktemp("hyperno-cache"))


@pytest.fixture
def one_torch_thread():
    """torch on one thread for the test: the dev VM's 2 cores are shared, and 2 threads spin."""
    torch = pytest.importorskip("torch")
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
