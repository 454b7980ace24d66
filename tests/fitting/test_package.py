"""The package's public names load on first use (PEP 562), each the object its module defines."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

import lasersurf.fitting as fitting


@pytest.mark.parametrize("name", fitting.__all__)
def test_every_public_name_is_its_modules_object(name):
    value = getattr(fitting, name)
    assert getattr(sys.modules[value.__module__], name) is value
    assert value.__module__.startswith("lasersurf.fitting.")
    assert name in dir(fitting)


def test_an_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="has no attribute 'fitt'"):
        fitting.fitt  # noqa: B018


def test_the_options_and_the_grid_load_no_scipy():
    probe = ("import sys, json\nfrom lasersurf.fitting import FitOptions, Grid, GridError\n"
             "print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", probe], check=True, capture_output=True, text=True).stdout
    loaded = set(json.loads(out.splitlines()[-1]))
    assert "lasersurf.fitting.grid" in loaded
    assert not {m for m in loaded if m == "scipy" or m.startswith("scipy.")}
    assert "lasersurf.fitting.adaptive" not in loaded
