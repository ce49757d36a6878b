"""Every test runs with a MAVLink signing key in the environment, as a deployed system would.

Signing is on by default in every real-time process (``wavehil.shared.signing``), so the
processes the tests start need a key; they inherit it from ``WAVEHIL_SIGNING_KEY``.
Session scope, so module-scoped fixtures that start a system see it too. A test
about key lookup removes or replaces it with ``monkeypatch`` (undone after it).
"""

import os

import pytest

from tests.support import TEST_SIGNING_KEY


@pytest.fixture(autouse=True, scope="session")
def _signing_key():
    saved = {k: os.environ.get(k) for k in ("WAVEHIL_SIGNING_KEY", "WAVEHIL_SIGNING_KEY_FILE")}
    os.environ["WAVEHIL_SIGNING_KEY"] = TEST_SIGNING_KEY.hex()
    os.environ.pop("WAVEHIL_SIGNING_KEY_FILE", None)
    yield
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
