"""Replies of the API: pre-encoded JSON values are carried as they are."""

from __future__ import annotations

import json

import numpy as np

from server.api.service import EncodedJson, encode_reply


def test_an_encoded_value_is_spliced_into_the_reply_verbatim() -> None:
    state = json.dumps({"t": 1.5, "joints": [0.0, 90.0]})
    text = encode_reply({"ok": True, "state": EncodedJson(state), "n": np.int64(3)})
    assert json.loads(text) == {"ok": True, "state": {"t": 1.5, "joints": [0.0, 90.0]}, "n": 3}
    assert state in text  # not decoded and encoded again
    assert json.loads(encode_reply({"state": EncodedJson("{}")})) == {"state": {}}


def test_a_plain_reply_is_plain_json() -> None:
    reply = {"ok": False, "error": "velocity = nan must be finite"}
    assert json.loads(encode_reply(reply)) == reply
