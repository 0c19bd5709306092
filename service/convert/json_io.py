"""JSON <-> proto for the REST adapter (google.protobuf.json_format, proto field names)."""

from __future__ import annotations

from google.protobuf import json_format
from google.protobuf.message import Message

from service.errors import InvalidRequest


def proto_from_json(data: dict, message_type: type[Message]) -> Message:
    """Parse a JSON dict (proto field names) into `message_type`; errors name the field."""
    try:
        return json_format.ParseDict(data, message_type(), ignore_unknown_fields=False)
    except json_format.ParseError as exc:
        raise InvalidRequest("body", str(exc)) from exc


def proto_to_json(msg: Message) -> dict:
    return json_format.MessageToDict(msg, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)
