import pytest

from controller.config import find_config_file, load_config, parse_config_text
from controller.errors import ConfigError


def test_defaults_load_and_are_loopback_only():
    config = load_config(None) if find_config_file(None) is None else parse_config_text("")
    assert config["driver"]["name"] == "sim"
    for endpoint in config["zenoh"]["listen"] + config["zenoh"]["connect"]:
        assert endpoint.startswith("tcp/127.0.0.1:")


def test_file_layers_over_defaults(tmp_path):
    path = tmp_path / "wmra.toml"
    path.write_text('[learning]\nchains = 3\n')
    config = load_config(path)
    assert config["learning"]["chains"] == 3
    assert config["learning"]["iterations"] == 1500
    assert config.source == str(path)


def test_unknown_key_names_key_and_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text('[learning]\nchain = 3\n')
    with pytest.raises(ConfigError, match=r"bad\.toml.*'learning\.chain'"):
        load_config(path)


def test_unknown_section_and_wrong_type(tmp_path):
    with pytest.raises(ConfigError, match="unknown key 'lerning'"):
        parse_config_text("[lerning]\nchains = 3\n", "x.toml")
    with pytest.raises(ConfigError, match="'learning.chains' must be an integer, got a string"):
        parse_config_text('[learning]\nchains = "3"\n', "x.toml")


def test_integer_accepted_for_number():
    config = parse_config_text("[learning]\nrate_hz = 20\n")
    assert config["learning"]["rate_hz"] == 20.0 and isinstance(config["learning"]["rate_hz"], float)


def test_env_var_lookup(tmp_path, monkeypatch):
    path = tmp_path / "env.toml"
    path.write_text('[driver]\nname = "kinova"\n')
    monkeypatch.setenv("WMRA_CONFIG", str(path))
    assert find_config_file(None) == path
    assert load_config(None)["driver"]["name"] == "kinova"
    # the flag wins over the environment
    other = tmp_path / "flag.toml"
    other.write_text("")
    assert find_config_file(other) == other


def test_missing_and_invalid_files(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[driver\n")
    with pytest.raises(ConfigError, match="broken.toml: not valid TOML"):
        load_config(broken)


def test_override_is_validated():
    config = parse_config_text("")
    config.override("learning.seed", 7)
    assert config["learning"]["seed"] == 7
    with pytest.raises(ConfigError, match="command line: unknown key 'learning.sed'"):
        config.override("learning.sed", 7)


def test_deploy_example_is_valid():
    from pathlib import Path

    example = Path(__file__).resolve().parents[2] / "deploy" / "wmra.toml"
    config = load_config(example)
    assert config.source == str(example)
