"""Where the real data is found (DESIGN.md, "Data"): HILO_DATA is taken at its word, and a folder
without the data's sets is not the data (the fixture skips on it instead of failing test by test)."""

from __future__ import annotations

import pytest

from hilo.data import paths


def test_hilo_data_that_is_no_folder_is_not_replaced_by_another_copy(tmp_path, monkeypatch):
    monkeypatch.setenv("HILO_DATA", str(tmp_path / "absent"))
    with pytest.raises(paths.DataNotFound, match="HILO_DATA=.*absent is not a folder"):
        paths.data_root()


def test_a_folder_without_the_data_sets_says_which_it_lacks(tmp_path, monkeypatch):
    (tmp_path / "walking").mkdir()
    monkeypatch.setenv("HILO_DATA", str(tmp_path))
    assert paths.data_root() == tmp_path
    assert paths.missing_sets(tmp_path) == ["emg", "ethucy", "legtracker"]


def test_the_fixture_skips_on_a_folder_without_the_data(tmp_path, monkeypatch):
    from conftest import shared_data

    monkeypatch.setenv("HILO_DATA", str(tmp_path))
    monkeypatch.delenv("CI", raising=False)
    with pytest.raises(pytest.skip.Exception, match="lacks the shared data's emg, ethucy"):
        shared_data.__wrapped__()  # the fixture's own body
