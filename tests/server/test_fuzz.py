"""A bounded, derandomised schemathesis run over the OpenAPI schema: no input gives a 5xx.

Schemathesis needs its schema when the module is collected, so the app lives on a temporary data
dir made at import (removed when the interpreter exits).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error

from aceslam.artifact.keys import generate_keypair, load_private_key
from aceslam_client.protocol import encode_rgbd_query
from server_helpers import Signer, make_env, random_query_arrays, tiny_map

_TMP = tempfile.TemporaryDirectory(prefix="aceslam-fuzz-")
_priv, _pub = generate_keypair(Path(_TMP.name) / "keys")
_SIGNER = Signer(load_private_key(_priv), _pub)
ENV = make_env(Path(_TMP.name), _SIGNER)
MAP_ID = ENV.upload(tiny_map(_SIGNER.private_key)).json()["map_id"]
schema = schemathesis.openapi.from_asgi("/openapi.json", ENV.client.app)


@schema.parametrize()
@settings(max_examples=25, derandomize=True, deadline=None, suppress_health_check=list(HealthCheck))
def test_no_server_errors(case):
    if case.path_parameters and "map_id" in case.path_parameters and str(case.path_parameters["map_id"]).startswith("0"):
        case.path_parameters["map_id"] = MAP_ID  # also reach the code behind the 404
    if case.path.endswith("/localize") and isinstance(case.body, bytes) and case.body[:1] == b"\0":
        case.body = encode_rgbd_query(*random_query_arrays(64))  # and a well-formed query now and then
    for who in ("a", "a_read"):
        response = case.call_and_validate(headers=ENV.h(who), checks=[not_a_server_error])
        assert response.status_code < 500, response.text
    response = case.call()  # unauthenticated
    assert response.status_code < 500, response.text
    if response.status_code >= 400:
        assert response.headers["content-type"][0].startswith("application/problem+json")
