"""The ``subject`` fixture: each suite module names its ``ROLE``; every provider in PROVIDERS is run."""

import pytest
from conformance_support import PROVIDERS


@pytest.fixture(params=PROVIDERS)
def subject(request):
    with request.param(request.module.ROLE) as s:
        yield s


@pytest.fixture
def instrument(subject):
    return subject.instrument
