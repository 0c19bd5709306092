"""The viz tests reuse the data tests' mini INTERACTION root fixture."""

from tests.unit.data.conftest import mini_root  # noqa: F401
