"""The ``zenoh.tls`` / ``zenoh.acl`` config sections, their mapping onto Zenoh's settings, and the
refusal of config and TLS files with unsafe permissions (docs/security.md)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
import yaml

from exo_daemon.config import ConfigError, ZenohACLConfig, ZenohConfig, ZenohTLSConfig, load_config
from exo_daemon.zenoh_link.security import acl_settings, security_settings, tls_settings
from exo_daemon.zenoh_link.session import zenoh_config

from .conftest import PKI

needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="chown to another user needs root")


def _write(path: Path, data: Any, mode: int = 0o640) -> Path:
    path.write_text(yaml.safe_dump(data))
    path.chmod(mode)
    return path


def _tls(pki: PKI) -> dict[str, Any]:
    return {"ca": str(pki.ca), "cert": str(pki.daemon.cert), "key": str(pki.daemon.key)}


def test_yaml_tls_and_acl_load(pki: PKI, tmp_path: Path) -> None:
    zen = {
        "listen": ["tls/127.0.0.1:7447"],
        "tls": _tls(pki),
        "acl": {"enabled": True, "label_publishers": ["manual-switch"], "mode_subscribers": ["motor"]},
    }
    cfg = load_config(_write(tmp_path / "c.yaml", {"zenoh": zen}))
    assert cfg.zenoh.tls.enabled and cfg.zenoh.tls.mtls and cfg.zenoh.tls.key == str(pki.daemon.key)
    assert cfg.zenoh.acl.label_publishers == ("manual-switch",)
    zenoh_config(cfg.zenoh)  # Zenoh accepts the mapped settings


@pytest.mark.parametrize(
    ("change", "key", "match"),
    [
        ({"ca": "/nonexistent/ca.pem"}, "zenoh.tls.ca", "No such file"),
        ({"cert": "relative.pem"}, "zenoh.tls.cert", "absolute path"),
        ({"key": ""}, "zenoh.tls.key", "set both or neither"),
        ({"ca": ""}, "zenoh.tls.ca", "ca is empty"),
        ({"cert": "", "key": ""}, "zenoh.tls.cert", "mtls is on"),
    ],
)
def test_bad_tls_settings_name_the_key(
    pki: PKI, tmp_path: Path, change: dict[str, str], key: str, match: str
) -> None:
    tls = _tls(pki) | change
    with pytest.raises(ConfigError, match=match) as err:
        load_config(_write(tmp_path / "c.yaml", {"zenoh": {"tls": tls}}))
    assert err.value.path == key


def test_plain_endpoint_next_to_tls_is_refused(pki: PKI, tmp_path: Path) -> None:
    zen = {"listen": ["tls/127.0.0.1:7447", "tcp/127.0.0.1:7448"], "tls": _tls(pki)}
    with pytest.raises(ConfigError, match="endpoints must be tls/") as err:
        load_config(_write(tmp_path / "c.yaml", {"zenoh": zen}))
    assert err.value.path == "zenoh.listen[1]"


def test_acl_needs_mtls(pki: PKI, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="needs tls with mtls") as err:
        load_config(_write(tmp_path / "c.yaml", {"zenoh": {"acl": {"enabled": True}}}))
    assert err.value.path == "zenoh.acl.enabled"
    with pytest.raises(ConfigError, match="duplicate") as err:
        load_config(_write(tmp_path / "c.yaml", {"zenoh": {"acl": {"mode_subscribers": ["a", "a"]}}}))
    assert err.value.path == "zenoh.acl.mode_subscribers[1]"


def test_tls_mapping(pki: PKI) -> None:
    t = ZenohTLSConfig(**_tls(pki))
    s = tls_settings(t)
    assert s["root_ca_certificate"] == str(pki.ca) and s["enable_mtls"] is True
    assert s["listen_certificate"] == s["connect_certificate"] == str(pki.daemon.cert)
    assert s["listen_private_key"] == s["connect_private_key"] == str(pki.daemon.key)
    assert security_settings(ZenohConfig()) == {}  # nothing configured: plain Zenoh, as before


def test_acl_mapping_is_default_deny_with_one_policy_per_role() -> None:
    a = acl_settings(
        ZenohACLConfig(enabled=True, label_publishers=("ui",), mode_subscribers=("m", "d")), "lab/x"
    )
    assert a["enabled"] is True and a["default_permission"] == "deny"
    assert {s["id"]: s["cert_common_names"] for s in a["subjects"]} == {
        "label_publishers": ["ui"],
        "mode_subscribers": ["m", "d"],
    }
    rules = {r["id"]: r for r in a["rules"]}
    label_rules = next(p["rules"] for p in a["policies"] if p["subjects"] == ["label_publishers"])
    assert sorted(label_rules) == ["label-put-in", "label-subscriber-out"]
    assert rules["label-put-in"]["key_exprs"] == ["lab/x/terrain/label"]
    mode_rules = next(p["rules"] for p in a["policies"] if p["subjects"] == ["mode_subscribers"])
    assert "label-put-in" not in mode_rules
    every_key = {k for r in a["rules"] for k in r["key_exprs"]}
    assert all(k.startswith("lab/x/") and "**" not in k for k in every_key)
    assert all(r["permission"] == "allow" for r in a["rules"])
    # a role with no names gets no subject and no policy (and so nothing)
    b = acl_settings(ZenohACLConfig(enabled=True, mode_subscribers=("m",)), "exo")
    assert [p["subjects"] for p in b["policies"]] == [["mode_subscribers"]]


@pytest.mark.parametrize("mode", [0o666, 0o646, 0o660, 0o620])
def test_config_file_writable_by_others_is_refused(tmp_path: Path, mode: int) -> None:
    path = _write(tmp_path / "c.yaml", {"loop": {"rate_hz": 33.0}}, mode)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    msg = str(err.value)
    assert str(path) in msg and "writable by group or others" in msg and f"chmod 640 {path}" in msg


@pytest.mark.parametrize("mode", [0o600, 0o640, 0o644, 0o400])
def test_config_file_with_safe_permissions_loads(tmp_path: Path, mode: int) -> None:
    path = _write(tmp_path / "c.yaml", {"loop": {"rate_hz": 20.0}}, mode)
    assert load_config(path).loop.rate_hz == 20.0


@needs_root
def test_config_file_owned_by_another_user_is_refused(tmp_path: Path) -> None:
    path = _write(tmp_path / "c.yaml", {}, 0o644)
    os.chown(path, 4242, 4242)
    with pytest.raises(ConfigError, match=r"owned by uid 4242.*chown root") as err:
        load_config(path)
    assert str(path) in str(err.value)


def test_config_symlink_to_unsafe_file_is_refused(tmp_path: Path) -> None:
    target = _write(tmp_path / "real.yaml", {}, 0o666)
    link = tmp_path / "link.yaml"
    link.symlink_to(target)
    with pytest.raises(ConfigError, match="writable by group or others"):
        load_config(link)


def test_private_key_readable_by_others_is_refused(pki: PKI, tmp_path: Path) -> None:
    key = tmp_path / "k.pem"
    key.write_bytes(pki.daemon.key.read_bytes())
    key.chmod(0o644)
    with pytest.raises(ConfigError, match=f"readable by others.*chmod 600 {key}") as err:
        load_config(_write(tmp_path / "c.yaml", {"zenoh": {"tls": _tls(pki) | {"key": str(key)}}}))
    assert err.value.path == "zenoh.tls.key"
    key.chmod(0o640)  # group-readable is allowed (systemd credentials may show an ACL mask there)
    load_config(_write(tmp_path / "c.yaml", {"zenoh": {"tls": _tls(pki) | {"key": str(key)}}}))


def test_ca_certificate_writable_by_others_is_refused(pki: PKI, tmp_path: Path) -> None:
    ca = tmp_path / "ca.pem"
    ca.write_bytes(pki.ca.read_bytes())
    ca.chmod(0o666)
    with pytest.raises(ConfigError, match=f"chmod 640 {ca}") as err:
        load_config(_write(tmp_path / "c.yaml", {"zenoh": {"tls": _tls(pki) | {"ca": str(ca)}}}))
    assert err.value.path == "zenoh.tls.ca"
