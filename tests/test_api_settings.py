"""``SWARMTRACK_API_STATION_CPUS``: the CPUs a mission's station flies on alone (the API's
process then runs on the others). A CPU list as taskset takes it, checked against the CPUs
this process may use; one that leaves the API nothing, or names a CPU not here, is refused
at start with the setting named."""

from __future__ import annotations

import os

import pytest
from pydantic import ValidationError

from api.settings import Settings, parse_cpu_list

pytestmark = pytest.mark.unit


def test_cpu_lists_parse_as_taskset_takes_them() -> None:
    assert parse_cpu_list("0") == {0}
    assert parse_cpu_list(" 0,2-3 ") == {0, 2, 3}
    assert parse_cpu_list("") is None and parse_cpu_list("none") is None
    for bad in ("x", "1-", "-1", "3-2", "0;1", "1.5", "0-99999"):
        with pytest.raises(ValueError):
            parse_cpu_list(bad)


def test_station_cpus_must_be_here_and_leave_the_api_one(
        monkeypatch: pytest.MonkeyPatch) -> None:
    here = sorted(os.sched_getaffinity(0))
    monkeypatch.setenv("SWARMTRACK_API_STATION_CPUS", "")
    assert Settings().station_cpu_set is None
    monkeypatch.setenv("SWARMTRACK_API_STATION_CPUS", f"{here[-1] + 1}")
    with pytest.raises(ValidationError, match="station_cpus"):
        Settings()
    monkeypatch.setenv("SWARMTRACK_API_STATION_CPUS", ",".join(map(str, here)))
    with pytest.raises(ValidationError, match="leave at least one CPU"):
        Settings()
    if len(here) >= 2:
        monkeypatch.setenv("SWARMTRACK_API_STATION_CPUS", str(here[0]))
        assert Settings().station_cpu_set == {here[0]}

