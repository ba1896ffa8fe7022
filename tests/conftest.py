import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# The suite compiles far more than it runs: udgs_jax.compile_options' faster compilation of
# track_step and render_view (1.3-1.5x, for a few % of their run time), set before udgs_jax is
# imported (here and in the CLI runs the tests start, which inherit it) unless set otherwise.
os.environ.setdefault("UDGS_FAST_COMPILE", "1")


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: long-running test (deselect with -m 'not slow')")
    # One persistent compilation cache for the session, in a fresh temporary folder: the
    # tests' SLAM runs differ mostly in host-side settings and compile the same XLA
    # programs, which then compile once per session instead of once per test (in this
    # process and in the CLI runs the tests start, which inherit the variable; pytest-xdist's
    # workers share it). The default cache (~/.cache/udgs_jax/jax) is left alone; a
    # UDGS_JAX_COMPILE_CACHE set beforehand is used as it is ('off': no cache).
    # tests/test_compile_cache.py sets its own in fresh interpreters.
    if "UDGS_JAX_COMPILE_CACHE" not in os.environ:
        import atexit
        import shutil
        import tempfile

        d = tempfile.mkdtemp(prefix="udgs_test_jax_cache_")
        atexit.register(shutil.rmtree, d, True)
        os.environ["UDGS_JAX_COMPILE_CACHE"] = d
    from udgs_jax.compile_cache import enable

    enable()


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    """The shared data folder (``$UDGS_SHARED`` or ``<repo>/../shared``)."""
    return Path(os.environ.get("UDGS_SHARED", REPO / ".." / "shared")).resolve()


def pytest_addoption(parser):
    parser.addoption("--run-slow", action="store_true", default=False,
                     help="also run tests marked slow (heavy end-to-end runs; the benchmarks run them)")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--run-slow"):
        return
    skip = pytest.mark.skip(reason="slow: run with --run-slow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip)


# The 6-frame synthetic TUM-layout sequence (tests/synthetic_tum.py) and its uninterrupted
# run: test_stream.py and test_checkpoint.py compare against the same reference, so it is
# rendered and run once per session.
@pytest.fixture(scope="session")
def synthetic6_dir(tmp_path_factory):
    from synthetic_tum import render_frames, write_sequence

    return write_sequence(tmp_path_factory.mktemp("synthetic6"), render_frames(6))


@pytest.fixture(scope="session")
def synthetic6_frames(synthetic6_dir):
    from synthetic_tum import open_synthetic

    s = open_synthetic(synthetic6_dir)
    return [s[i] for i in range(len(s))]


@pytest.fixture(scope="session")
def synthetic6_reference(synthetic6_frames):
    from synthetic_tum import CFG
    from udgs_jax import slam

    return slam.run(synthetic6_frames, CFG)
