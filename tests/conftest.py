"""Shared test fixtures: a private compiled-function cache for the session."""

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory: pytest.TempPathFactory) -> None:
    import os

    if "HYPERNO_CACHE_DIR" not in os.environ:
        os.environ["HYPERNO_CACHE_DIR"] = str(tmp_path_factory.mktemp("hyperno-cache"))
