"""Zenoh TLS / mutual TLS and access control from the YAML ``zenoh.tls`` / ``zenoh.acl`` sections
(docs/security.md).

Pure mapping from the validated config to eclipse-zenoh 1.x settings: ``transport/link/tls`` and
``access_control``. The ACL is default-deny and names each flow the daemon needs (docs/protocol.md):

- label publishers: the daemon's subscriber on ``<prefix>/terrain/label`` is announced to them
  (egress ``declare_subscriber``) and their ``put`` on it is let in (ingress);
- mode subscribers: their subscribers on the outputs are let in and the outputs' ``put`` go out;
  they may query ``<prefix>/query/*`` (the replies go out) and watch the ``<prefix>/alive`` token.

Everything else from a peer (its own queryables, tokens, puts elsewhere) is dropped. Subjects are
certificate common names, so ACL needs TLS with ``mtls`` (enforced by the config schema).
"""

from __future__ import annotations

from typing import Any

from ..config import ZenohACLConfig, ZenohConfig, ZenohTLSConfig
from .protocol import Keys

LABEL_PUBLISHERS = "label_publishers"
MODE_SUBSCRIBERS = "mode_subscribers"


def tls_settings(tls: ZenohTLSConfig) -> dict[str, Any]:
    """The ``transport/link/tls`` object; one certificate serves listening and connecting.

    Zenoh only sends a client certificate when ``enable_mtls`` is on at the connecting side too.
    """
    out: dict[str, Any] = {
        "root_ca_certificate": tls.ca,
        "enable_mtls": tls.mtls,
        "verify_name_on_connect": tls.verify_name,
    }
    if tls.cert:
        out |= {
            "listen_certificate": tls.cert,
            "listen_private_key": tls.key,
            "connect_certificate": tls.cert,
            "connect_private_key": tls.key,
        }
    return out


def _rule(rule_id: str, flow: str, messages: list[str], key_exprs: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "permission": "allow",
        "flows": [flow],
        "messages": messages,
        "key_exprs": key_exprs,
    }


def acl_settings(acl: ZenohACLConfig, prefix: str) -> dict[str, Any]:
    """The ``access_control`` object: default deny, allow rules per role, subjects by common name."""
    if not acl.enabled:
        return {"enabled": False}
    k = Keys(prefix)
    outputs = [k.mode, k.probs, k.predictions, k.status]
    queries = [f"{prefix}/query/*"]
    rules = [
        _rule("label-subscriber-out", "egress", ["declare_subscriber"], [k.label]),
        _rule("label-put-in", "ingress", ["put"], [k.label]),
        _rule("outputs-subscribe-in", "ingress", ["declare_subscriber"], outputs),
        _rule("outputs-put-out", "egress", ["put"], outputs),
        _rule("queryables-out", "egress", ["declare_queryable"], queries),
        _rule("query-in", "ingress", ["query"], queries),
        _rule("reply-out", "egress", ["reply"], queries),
        _rule("alive-token-out", "egress", ["liveliness_token"], [k.alive]),
        _rule("alive-watch-in", "ingress", ["declare_liveliness_subscriber", "liveliness_query"], [k.alive]),
    ]
    roles = {
        LABEL_PUBLISHERS: (acl.label_publishers, ["label-subscriber-out", "label-put-in"]),
        MODE_SUBSCRIBERS: (
            acl.mode_subscribers,
            [r["id"] for r in rules if not r["id"].startswith("label-")],
        ),
    }
    subjects = [{"id": role, "cert_common_names": list(cns)} for role, (cns, _) in roles.items() if cns]
    policies = [
        {"id": role, "rules": rule_ids, "subjects": [role]} for role, (cns, rule_ids) in roles.items() if cns
    ]
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def security_settings(cfg: ZenohConfig) -> dict[str, Any]:
    """Zenoh config key → value for TLS and ACL; empty when neither is configured."""
    out: dict[str, Any] = {}
    if cfg.tls.enabled:
        out["transport/link/tls"] = tls_settings(cfg.tls)
    if cfg.acl.enabled:
        out["access_control"] = acl_settings(cfg.acl, cfg.prefix)
    return out
