"""Who may say what on the SCOUT bus: the Zenoh access-control policy of the secured deployment.

Pure data: ``ROLES`` says which keys each service publishes and which queryables it serves; ``access_control``
turns it into the ``access_control`` section of the router's Zenoh configuration. The policy is deny-by-default:

- reading is open to every authenticated role (subscribe, query, liveliness queries/subscribers), and the router may
  deliver any put, reply or liveliness token to anyone;
- writing is owned: a role may put/delete only on its own published keys, declare queryables and send replies only
  on its own queryables and ``diag/<role>``, and declare only its own liveliness token ``alive/<role>``.

So perception cannot publish ``planner/goal`` or pretend to be the planner (its ``alive/planner`` token is dropped).
A role is matched by its user name (user/password authentication) and, with ``mtls=True``, also by the common name
of its client certificate (both must match). The ACL is enforced by the router only, so secured services must run
in ``client`` mode: peers would mesh with each other directly and bypass it.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from common import keys as K


@dataclass(frozen=True)
class Role:
    """What one process may write: published keys and served queryables (robot-relative keys of ``K.KEYS``)."""

    publishes: tuple[str, ...] = ()
    serves: tuple[str, ...] = ()


# The table of the deployment: which process publishes and serves which keys. ``launcher`` is the mission tool
# (``scout run``, Node name "launcher"); ``bus-tool`` is ``scout bus ...`` (read-only, plus its own token).
ROLES: dict[str, Role] = {
    "sim": Role(publishes=(K.FRAME, K.GOAL_RESULT), serves=(K.OCCUPANCY, K.ROBOT, K.GROUND_TRUTH)),
    "perception": Role(publishes=(K.OBSERVATIONS,), serves=(K.VOCABULARY,)),
    "graph": Role(publishes=(K.GRAPH_UPDATE,), serves=(K.GRAPH_STATE, K.GRAPH_QUERY)),
    "planner": Role(publishes=(K.GOAL, K.MISSION_STATUS, K.MISSION_COMMAND_REPLY), serves=(K.MISSION_COMMAND,)),
    "launcher": Role(publishes=(K.MISSION_COMMAND,)),
    "bus-tool": Role(),
}

READ_MESSAGES = ["declare_subscriber", "query", "declare_liveliness_subscriber", "liveliness_query"]
DELIVER_MESSAGES = ["put", "delete", "reply", "liveliness_token", "declare_queryable"]


def validate_roles(roles: Mapping[str, Role]) -> None:
    """Raise ValueError unless every key is a known key of the right kind and every key has exactly one writer."""
    owner: dict[tuple[str, str], str] = {}
    for name, role in roles.items():
        if not name or any(c in name for c in "/*$?#"):  # a role name becomes one key chunk: alive/<name>
            raise ValueError(f"invalid role name {name!r}")
        for key in role.publishes:
            if key not in K.KEYS or K.KEYS[key].queryable:
                raise ValueError(f"role {name}: {key!r} is not a published key of common.keys")
        for key in role.serves:
            if key not in K.KEYS or not (K.KEYS[key].queryable or K.KEYS[key].answers):
                raise ValueError(f"role {name}: {key!r} is not a queryable or command key of common.keys")
        # A command key (``answers``) has one publisher (who commands) and one server (who answers queries on it).
        for kind, keys in (("publish", role.publishes), ("serve", role.serves)):
            for key in keys:
                if (kind, key) in owner:
                    raise ValueError(f"{key!r} is written by both {owner[kind, key]} and {name}")
                owner[kind, key] = name


def _prefixed(namespace: str, robots: Iterable[str], rel_keys: Iterable[str]) -> list[str]:
    # Access control sees keys as they travel, i.e. with the Zenoh namespace in front.
    ns = f"{namespace}/" if namespace else ""
    return [f"{ns}scout/{robot}/{rel}" for robot in robots for rel in rel_keys]


def access_control(
    *,
    roles: Mapping[str, Role] = ROLES,
    robots: Iterable[str] = ("*",),
    namespace: str = "",
    mtls: bool = True,
) -> dict[str, Any]:
    """The ``access_control`` section of the router's Zenoh config for ``roles``.

    ``robots``: robot names the roles may write for (``"*"``: any robot); ``namespace``: the Zenoh namespace the
    clients use ("" for none); ``mtls``: also require the client certificate's common name to equal the role.
    """
    validate_roles(roles)
    robots = list(robots)
    for robot in robots:
        if robot != "*":
            K.full_key(robot, "x")
    everything = _prefixed(namespace, ["**"], [""])[0].rstrip("/")  # "<ns>/scout/**"
    rules: list[dict[str, Any]] = [
        {"id": "read", "permission": "allow", "flows": ["ingress", "egress"], "messages": READ_MESSAGES,
         "key_exprs": [everything]},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": DELIVER_MESSAGES,
         "key_exprs": [everything]},
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    for name, role in roles.items():
        own_rules = [f"{name}-token"]
        rules.append({"id": f"{name}-token", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"],
                      "key_exprs": _prefixed(namespace, robots, [f"{K.ALIVE}/{name}"])})
        rules.append({"id": f"{name}-serve", "permission": "allow", "flows": ["ingress"],
                      "messages": ["declare_queryable", "reply"],
                      "key_exprs": _prefixed(namespace, robots, [*role.serves, f"{K.DIAG}/{name}"])})
        own_rules.append(f"{name}-serve")
        if role.publishes:
            rules.append({"id": f"{name}-publish", "permission": "allow", "flows": ["ingress"],
                          "messages": ["put", "delete"], "key_exprs": _prefixed(namespace, robots, role.publishes)})
            own_rules.append(f"{name}-publish")
        subject: dict[str, Any] = {"id": name, "usernames": [name]}
        if mtls:
            subject["cert_common_names"] = [name]
        subjects.append(subject)
        policies.append({"id": name, "rules": ["read", "deliver", *own_rules], "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def router_config(
    *,
    listen: list[str],
    certs_dir: str,
    users_file: str,
    mtls: bool = True,
    roles: Mapping[str, Role] = ROLES,
    robots: Iterable[str] = ("*",),
    namespace: str = "",
) -> dict[str, Any]:
    """A whole secured router configuration (zenohd ``-c`` file): TLS listen endpoints with the certificates of
    ``scripts/make_certs.sh`` under ``certs_dir``, the user/password dictionary ``users_file``, and the ACL."""
    for ep in listen:
        if not ep.startswith("tls/"):
            raise ValueError(f"secured router endpoints must be tls/HOST:PORT, got {ep!r}")
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {"tls": {
                "root_ca_certificate": f"{certs_dir}/ca.pem",
                "listen_certificate": f"{certs_dir}/router.pem",
                "listen_private_key": f"{certs_dir}/router.key",
                "enable_mtls": mtls,
            }},
            "auth": {"usrpwd": {"dictionary_file": users_file}},
        },
        "access_control": access_control(roles=roles, robots=robots, namespace=namespace, mtls=mtls),
    }
