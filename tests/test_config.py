import os
import subprocess
import sys

import pytest

from vtol_offboard.config import Config, ConfigError, check, from_dict, load

EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "examples", "vtol-offboard.toml")


def test_defaults_and_empty_file(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text("")
    assert load(str(f)) == Config()
    assert load(None).streams.imu_hz == 250.0


def test_example_config_is_valid():
    cfg = load(EXAMPLE)
    assert cfg.link.component_id == 191
    # "every key shown with its default": the example is the defaults, key for key
    assert cfg == Config(), [n for n in Config.__dataclass_fields__ if getattr(cfg, n) != getattr(Config(), n)]
    import tomllib
    with open(EXAMPLE, "rb") as f:
        written = tomllib.load(f)
    for section, cls in (("gains", type(Config().gains)), ("thrust", type(Config().thrust)),
                         ("takeoff", type(Config().takeoff)), ("reference", type(Config().reference)),
                         ("limits", type(Config().limits)), ("disturbance", type(Config().disturbance))):
        missing = set(cls.__dataclass_fields__) - set(written.get(section, {}))
        assert not missing, f"examples/vtol-offboard.toml [{section}] lacks {sorted(missing)}"


@pytest.mark.parametrize("toml,key,rule", [
    ("[gains]\nkp = 5.0\nkv = 5.0\n", "gains", "kp + kv + ki_bound < g"),
    ("[gains]\nkp = 5.0\nkv = 5.0\nki = 0.0\n", "gains", "kp + kv < g"),
    ("[gains]\nk1 = -1\n", "gains.k1", "must be > 0"),
    ("[thrust]\nhover_thrust = 1.2\n", "thrust.hover_thrust", "must be < 1"),
    ("[thrust]\nmodel = 'cubic'\n", "thrust.model", "must be one of"),
    ("[streams]\nimu_hz = 'fast'\n", "streams.imu_hz", "must be a number"),
    ("[position]\nsource = 'rtk'\n", "position.source", "must be one of"),
    ("[geofence]\nnorth = [10, -10]\n", "geofence.north", "min must be below max"),
    ("[magfield]\nvector = [0, 0]\n", "magfield.vector", "three numbers"),
    ("[failsafe]\naction = 'panic'\n", "failsafe.action", "must be one of"),
    ("[failsafe]\nimu_timeout_s = 0\n", "failsafe.imu_timeout_s", "must be > 0"),
    ("[signing]\nkey_file = 'missing.key'\n", "signing.key_file", "No such file"),
    ("[link]\nsystem_id = 300\n", "link.system_id", "must be <= 255"),
    ("[bogus]\nx = 1\n", "bogus", "unknown section"),
    ("[gains]\nkq = 1\n", "gains.kq", "unknown key"),
])
def test_errors_name_key_and_rule(tmp_path, toml, key, rule):
    f = tmp_path / "c.toml"
    f.write_text(toml)
    with pytest.raises(ConfigError) as e:
        load(str(f))
    assert e.value.key == key
    assert rule in str(e.value)
    assert str(f) in str(e.value)
    assert check(str(f))


def test_signing_key_file_relative_to_config(tmp_path):
    (tmp_path / "k.key").write_text("ab" * 32)
    f = tmp_path / "c.toml"
    f.write_text("[signing]\nkey_file = 'k.key'\n")
    cfg = load(str(f))
    assert cfg.signing.key_file == str(tmp_path / "k.key")


def test_cli_config_check(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[thrust]\nhover_thrust = 0\n")
    r = subprocess.run([sys.executable, "-m", "vtol_offboard.cli", "config", "check", str(f)],
                       capture_output=True, text=True)
    assert r.returncode == 1 and "thrust.hover_thrust" in r.stderr
    r = subprocess.run([sys.executable, "-m", "vtol_offboard.cli", "config", "check", EXAMPLE],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith("OK")


def test_from_dict_cross_rule():
    with pytest.raises(ConfigError) as e:
        from_dict({"geofence": {"down": [-3.0, 1.0]}})
    assert e.value.key == "geofence.down"
