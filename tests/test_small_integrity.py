"""Small integrity cases of issue 33: a repeated --set key (a blank FLEXCONTACT_CFLAGS:
tests/test_cflags.py)."""

import pytest

import flexcontact as fc
from flexcontact.scenarios import parse_set_options


def test_a_repeated_set_key_is_refused():
    with pytest.raises(fc.ConfigError, match=r"--set e is given twice \('0.1' and '0.9'\)"):
        parse_set_options(["e=0.1", "h=1e-3", "e=0.9"])
    assert parse_set_options(["e=0.1", "h=1e-3"]) == {"e": "0.1", "h": "1e-3"}
