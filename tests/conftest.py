"""Session-wide test configuration.

* float64 is enabled and JAX's dtype promotion is ``strict``, so that any implicit mixing of
  dtypes (float32 with float64, int32 with int64) in the library raises instead of silently
  widening.  This happens at import, before any test module imports jaxmpm.
* matplotlib draws with the non-interactive Agg backend.
* hypothesis: no per-example deadline (the first example of a shape pays for JAX's tracing),
  50 examples per property.
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")

import matplotlib  # noqa: E402

matplotlib.use("Agg")

import pytest  # noqa: E402
from hypothesis import settings  # noqa: E402

settings.register_profile("jaxmpm", deadline=None, max_examples=50)
settings.load_profile("jaxmpm")


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "standard_promotion: run the test under jax_numpy_dtype_promotion='standard'. Only a "
        "workaround for the known library bug that jaxmpm.grid.stencil mixes int32 and int64 "
        "(grid.py, `jnp.asarray(grid.cells)`), which raises under 'strict'; "
        "tests/test_shape.py::test_stencil_under_strict_promotion is xfail(strict=True) on "
        "that bug and starts failing once it is fixed, at which point drop this marker.",
    )


@pytest.fixture(autouse=True)
def _standard_promotion_if_marked(request):
    if request.node.get_closest_marker("standard_promotion") is None:
        yield
        return
    with jax.numpy_dtype_promotion("standard"):
        yield
