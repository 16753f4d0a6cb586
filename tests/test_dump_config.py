"""`fgloc dump-config --method fg|mcl` prints defaults that --config reads back unchanged."""

import pytest

from conftest import run_cli


@pytest.mark.parametrize("method", ["fg", "mcl"])
def test_dump_config_round_trips(method, tmp_path):
    from fgloc.method_config import default_method_config, load_method_config

    res = run_cli("dump-config", "--method", method)
    assert res.code == 0, res.stderr
    path = tmp_path / "defaults.yaml"
    path.write_text(res.stdout)
    loaded = load_method_config(method, path)
    default = default_method_config(method)
    if method == "fg":
        assert loaded.graph == default.graph and loaded.base == default.base
        assert "recovery:" in res.stdout and len(default.graph.recovery.model_fields) <= 15
    else:
        assert loaded == default and "ros__parameters" in res.stdout
