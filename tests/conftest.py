import logging

import pytest


@pytest.fixture(scope="session", autouse=True)
def _quiet_maniskill():
    logging.getLogger("mani_skill").setLevel(logging.ERROR)
