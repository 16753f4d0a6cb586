"""`fgloc dump-config --method fg|mcl` prints defaults that --config reads back unchanged."""

import pytest

from conftest import run_cli


@pytest.mark.parametrize("method", ["fg", "mcl"])
def test_dump_config_round_trips(method, tmp_path):
    from fgloc.estimators import method_module

    res = run_cli("dump-config", "--method", method)
    assert res.code == 0, res.stderr
    path = tmp_path / "defaults.yaml"
    path.write_text(res.stdout)
    module = method_module(method)
    loaded = module.load_config(path)
    default = module.load_config(None)
    if method == "fg":
        assert loaded.graph == default.graph and loaded.base == default.base
        assert "recovery:" in res.stdout and len(default.graph.recovery.model_fields) <= 15
    else:
        assert loaded == default and "ros__parameters" in res.stdout
