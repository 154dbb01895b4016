"""What schemathesis cannot learn from the OpenAPI document, stated once, narrowly.

Three parts. Two refusals of schema-valid requests that are correct; a check that only
acknowledged writes change what the reads return, each read back and audited; and a
check that every status the document lists is answered in the run.

Two refusals of schema-valid requests are correct, and only these two:

- A conditional write whose `If-Match` names no current revision gets 412. The pattern
  of `If-Match` is in the document, but which revision is current depends on the
  requests before, so a value drawn from the pattern is usually stale.
- `PUT /v1/params` gets 422 when a bound set by another field is broken
  (`comfort_accel_mps2 <= full_throttle_accel_mps2 <= max_accel_mps2`): JSON Schema
  cannot compare two fields, so the document says it in words.

Each is recognised by checking the request against the rule, not by its status: a 412
for an `If-Match` that names the current revision, or a 422 for parameters that keep
the bounds between fields, is still reported.
"""

import os
import re

import requests
import schemathesis

# positive_data_acceptance: "Schema-valid request rejected".
REJECTED_POSITIVE_DATA = "ST202"
DEFAULT_FULL_THROTTLE_ACCEL_MPS2 = 3.0
STRONG_TAG = re.compile(r'(?:^|,)[ \t]*"([!#-~]*)"')


def _header(case, name):
    for key, value in (case.headers or {}).items():
        if key.lower() == name.lower():
            return value
    return None


def _stale_if_match(case, response):
    """A 412 whose `If-Match` names no strong tag equal to the current ETag."""
    if response.status_code != 412:
        return False
    sent = _header(case, "If-Match")
    if sent is None or sent.strip(" \t") == "*":
        return False
    current = response.json().get("current_etag", "")
    return current.strip('"') not in STRONG_TAG.findall(sent)


def _bound_between_fields_broken(case, response):
    """A 422 from `PUT /v1/params` for parameters that break a bound between fields."""
    if response.status_code != 422 or case.operation.path != "/v1/params":
        return False
    body = case.body
    if not isinstance(body, dict):
        return False
    try:
        comfort = float(body["comfort_accel_mps2"])
        most = float(body["max_accel_mps2"])
        full = float(body.get("full_throttle_accel_mps2", DEFAULT_FULL_THROTTLE_ACCEL_MPS2))
    except (KeyError, TypeError, ValueError):
        return False
    named = response.json().get("field")
    return named in ("comfort_accel_mps2", "full_throttle_accel_mps2") and not (
        comfort <= most and comfort <= full <= most
    )


@schemathesis.hook
def filter_failure(context, failure, case, response):
    if failure.code != REJECTED_POSITIVE_DATA:
        return True
    return not (_stale_if_match(case, response) or _bound_between_fields_broken(case, response))


# --- Acknowledged writes, and only they, change what the reads return ----------------
#
# schemathesis checks each response on its own. What it cannot know is the service's
# state: that a refused write changed nothing, and that an acknowledged one changed what
# it said, was written to the audit log, and nothing else. The state an operator can
# read is the rules, the parameters and the audit log; each write is read back against
# it, before and after.

# Set by tests/tests/suite/api_conformance.rs: the controller under test, and its token.
API_BASE = os.environ["CROSSWALK_API_BASE"]
API_TOKEN = os.environ["CROSSWALK_API_TOKEN"]
WRITES = ("PUT", "POST", "PATCH", "DELETE")
_views = {}


def _read(path):
    reply = requests.get(
        API_BASE + path, headers={"Authorization": f"Bearer {API_TOKEN}"}, timeout=30
    )
    reply.raise_for_status()
    return reply.headers.get("ETag"), reply.json()


def _state():
    _, rules = _read("/v1/rules")
    params_tag, params = _read("/v1/params")
    _, audit = _read("/v1/audit?limit=1")
    return {
        "rules": {rule["state_code"]: rule for rule in rules["rules"]},
        "params": (params_tag, params),
        "newest": (audit["entries"] or [None])[0],
    }


def _is_write(case):
    return case.method.upper() in WRITES


@schemathesis.hook
def before_call(context, case, kwargs):
    if _is_write(case):
        _views[id(case)] = [_state(), None]


@schemathesis.hook
def after_call(context, case, response):
    if id(case) in _views:
        _views[id(case)][1] = _state()


def _contains(part, whole):
    """`part` is in `whole`: every field it gives has the same value (4 == 4.0)."""
    if isinstance(part, dict):
        return isinstance(whole, dict) and all(
            key in whole and _contains(value, whole[key]) for key, value in part.items()
        )
    if isinstance(part, list):
        return (
            isinstance(whole, list)
            and len(part) == len(whole)
            and all(_contains(a, b) for a, b in zip(part, whole))
        )
    return part == whole


def _unchanged_but(before, after, rule=None, params=False):
    """What the write did not name is as it was."""
    for code, view in before["rules"].items():
        if code != rule and after["rules"].get(code) != view:
            raise AssertionError(f"the write changed the rule of {code}, which it did not name")
    if set(after["rules"]) != set(before["rules"]):
        raise AssertionError("the write changed which states have rules")
    if not params and after["params"] != before["params"]:
        raise AssertionError("the write changed the parameters, which it did not name")


def _audited(before, after, action, target, value):
    newest = after["newest"]
    if newest is None or newest == before["newest"]:
        raise AssertionError(f"the acknowledged write is not in the audit log ({action} {target})")
    if (newest["action"], newest["target"]) != (action, target):
        raise AssertionError(
            f"the audit log's newest entry is {newest['action']} {newest['target']}, not {action} {target}"
        )
    if newest["after"] != value:
        raise AssertionError(f"the audit entry's `after` is {newest['after']}, but the read gives {value}")


def _acknowledged(case, response, before, after):
    path = case.operation.path
    code = (case.path_parameters or {}).get("state")
    if case.method.upper() == "PUT" and path == "/v1/rules/{state}":
        now = after["rules"][code]
        if not now["overridden"] or not _contains(case.body, now["rule"]):
            raise AssertionError(f"PUT {code} was acknowledged, but the rule read back is {now}")
        if response.json() != now:
            raise AssertionError(f"PUT {code} answered {response.json()}, but the read gives {now}")
        _unchanged_but(before, after, rule=code)
        _audited(before, after, "put_rule", f"rules/{code}", now["rule"])
    elif case.method.upper() == "DELETE" and path == "/v1/rules/{state}/override":
        now = after["rules"][code]
        if now["overridden"] or now["rule"] != now["shipped"]["rule"]:
            raise AssertionError(f"the override of {code} was removed, but the rule read back is {now}")
        _unchanged_but(before, after, rule=code)
        if before["rules"][code]["overridden"]:
            _audited(before, after, "delete_rule", f"rules/{code}", now["rule"])
        elif after != before:
            raise AssertionError(f"{code} had no override, yet removing it changed the reads")
    elif case.method.upper() == "PUT" and path == "/v1/params":
        tag, now = after["params"]
        if not _contains(case.body, now):
            raise AssertionError(f"the parameters were acknowledged, but read back as {now}")
        # schemathesis gives a response's headers with lower-case names, as lists.
        sent = (response.headers.get("etag") or [None])[0]
        if sent != tag:
            raise AssertionError(f"the write's ETag {sent} is not the read's {tag}")
        _unchanged_but(before, after, params=True)
        _audited(before, after, "put_params", "params", now)
    else:
        raise AssertionError(
            f"{case.method} {path} was acknowledged, and this check does not know what it writes: "
            "teach `_acknowledged` to read it back"
        )


@schemathesis.check
def acknowledged_writes_only(ctx, response, case):
    """A refused write changes nothing; an acknowledged one is read back and audited."""
    views = _views.pop(id(case), None)
    if views is None or views[1] is None:
        return None
    before, after = views
    if 200 <= response.status_code < 300:
        _acknowledged(case, response, before, after)
    elif after != before:
        raise AssertionError(f"a refused write ({response.status_code}) changed what the reads return")
    return None


# --- Every status the document lists is answered ------------------------------------
#
# A status no request ever gets is either dead documentation or code no test reached.
# Those a fuzzer does not provoke are left to
# services/controller/tests/integration/http_refusals.rs, which reads this line: no
# token or a wrong one, a path that is not UTF-8, a stale revision, a body too slow or
# too large, and the service not ready.
ENVIRONMENT_STATUSES = (400, 401, 403, 408, 412, 413, 503)


@schemathesis.check
class every_documented_status_answered:
    """Over the run, each operation answered every status it documents."""

    def __init__(self):
        self.documented = {}
        self.seen = {}

    def after_response(self, ctx, response, case):
        label = case.operation.label
        responses = case.operation.definition.raw.get("responses", {})
        self.documented[label] = {int(s) for s in responses if s.isdigit()}
        self.seen.setdefault(label, set()).add(response.status_code)

    def after_run(self, ctx):
        missing = []
        for label, documented in sorted(self.documented.items()):
            # A 500 is documented for honesty, not provoked.
            never = {s for s in documented - self.seen[label] if s < 500}
            never -= set(ENVIRONMENT_STATUSES)
            if never:
                missing.append(f"{label}: {sorted(never)} (answered: {sorted(self.seen[label])})")
        if missing:
            raise AssertionError("documented statuses never answered:\n" + "\n".join(missing))
