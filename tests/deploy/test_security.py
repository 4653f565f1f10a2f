"""The access-control policy built by common.security, checked against hand-written expectations."""

from __future__ import annotations

import json

import pytest
import zenoh

from common import keys as K
from common.security import ROLES, Role, access_control, router_config, validate_roles


def _rule(acl: dict, rule_id: str) -> dict:
    (rule,) = [r for r in acl["rules"] if r["id"] == rule_id]
    return rule


def test_every_key_has_exactly_one_writer_and_every_service_a_role() -> None:
    writers = [key for role in ROLES.values() for key in (*role.publishes, *role.serves)]
    commands = [key for key, spec in K.KEYS.items() if spec.answers is not None]  # one commands, one answers
    assert sorted(writers) == sorted([*K.KEYS, *commands])
    assert set(K.SERVICES) <= set(ROLES)


def test_perception_may_write_only_observations_vocabulary_and_its_own_token() -> None:
    acl = access_control(robots=["robot0", "robot1"], namespace="fleet")
    assert acl["default_permission"] == "deny"
    assert _rule(acl, "perception-publish") == {
        "id": "perception-publish", "permission": "allow", "flows": ["ingress"], "messages": ["put", "delete"],
        "key_exprs": ["fleet/scout/robot0/perception/observations", "fleet/scout/robot1/perception/observations"]}
    assert _rule(acl, "perception-serve")["key_exprs"] == [
        "fleet/scout/robot0/perception/vocabulary", "fleet/scout/robot0/diag/perception",
        "fleet/scout/robot1/perception/vocabulary", "fleet/scout/robot1/diag/perception"]
    assert _rule(acl, "perception-token")["key_exprs"] == ["fleet/scout/robot0/alive/perception",
                                                           "fleet/scout/robot1/alive/perception"]
    (policy,) = [p for p in acl["policies"] if p["id"] == "perception"]
    assert policy == {"id": "perception", "subjects": ["perception"],
                      "rules": ["read", "deliver", "perception-token", "perception-serve", "perception-publish"]}
    (subject,) = [s for s in acl["subjects"] if s["id"] == "perception"]
    assert subject == {"id": "perception", "usernames": ["perception"], "cert_common_names": ["perception"]}
    # No ingress put rule of perception's policy covers planner/goal.
    own = [_rule(acl, r) for r in policy["rules"]]
    assert not any("put" in r["messages"] and "ingress" in r["flows"] and any("planner/goal" in k or
                   k.endswith("/**") for k in r["key_exprs"]) for r in own)


def test_reading_is_open_but_only_on_scout_keys() -> None:
    acl = access_control()
    assert _rule(acl, "read")["key_exprs"] == ["scout/**"]
    assert _rule(acl, "deliver")["flows"] == ["egress"]
    assert _rule(acl, "planner-publish")["key_exprs"] == ["scout/*/planner/goal", "scout/*/mission/status",
                                                          "scout/*/mission/command_reply"]
    assert "scout/*/mission/command" in _rule(acl, "planner-serve")["key_exprs"]  # queries on the command key
    assert "planner-publish" in next(p["rules"] for p in acl["policies"] if p["id"] == "planner")
    assert "bus-tool-publish" not in {r["id"] for r in acl["rules"]}  # read-only tool
    assert all("cert_common_names" not in s for s in access_control(mtls=False)["subjects"])


@pytest.mark.parametrize("roles, message", [
    ({"x": Role(publishes=("planner/goalz",))}, "not a published key"),
    ({"x": Role(publishes=(K.GRAPH_STATE,))}, "not a published key"),
    ({"x": Role(serves=(K.GOAL,))}, "not a queryable or command key"),
    ({"a": Role(publishes=(K.GOAL,)), "b": Role(publishes=(K.GOAL,))}, "written by both"),
    ({"a/b": Role()}, "invalid role name"),
])
def test_bad_role_tables_are_rejected(roles: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        validate_roles(roles)


def test_zenoh_accepts_the_generated_configuration() -> None:
    conf = zenoh.Config()
    conf.insert_json5("access_control", json.dumps(access_control()))
    full = router_config(listen=["tls/0.0.0.0:7447"], certs_dir="/certs", users_file="/certs/users.txt")
    zenoh.Config.from_json5(json.dumps(full))
    with pytest.raises(ValueError, match="tls/"):
        router_config(listen=["tcp/0.0.0.0:7447"], certs_dir="/c", users_file="/c/u")
