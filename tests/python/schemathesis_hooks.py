"""What schemathesis cannot learn from the OpenAPI document, stated once, narrowly.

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

import re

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
