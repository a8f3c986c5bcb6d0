"""Edited copies of recorded episodes, for tests that need a damaged or altered file."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer


def rewrite_mcap(src: Path, dst: Path, header: dict[str, str] | None = None, drop_topic: str | None = None,
                 edit: Callable[[str, bytes], bytes] | None = None) -> None:
    """A copy of an episode file with fields of its header metadata replaced, one topic left out,
    or each message's data passed through `edit(topic, data)`."""
    with open(src, "rb") as f:
        reader = make_reader(f)
        metadata = [(m.name, dict(m.metadata)) for m in reader.iter_metadata()]
        messages = list(reader.iter_messages())
    with open(dst, "wb") as out:
        writer = Writer(out)
        writer.start()
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for schema, channel, message in messages:
            if channel.topic == drop_topic:
                continue
            if schema.id not in schemas:
                schemas[schema.id] = writer.register_schema(schema.name, schema.encoding, schema.data)
            if channel.id not in channels:
                channels[channel.id] = writer.register_channel(channel.topic, channel.message_encoding,
                                                               schemas[schema.id])
            data = edit(channel.topic, message.data) if edit else message.data
            writer.add_message(channels[channel.id], message.log_time, data, message.publish_time)
        for name, fields in metadata:
            if header is not None and "config" in fields:
                fields = {**fields, **header}
            writer.add_metadata(name, fields)
        writer.finish()
