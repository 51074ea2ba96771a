"""The Zenoh link: outputs, labels in, queryables and liveliness; see docs/protocol.md."""

from .protocol import ProtocolError
from .publisher import ZenohOutputs
from .session import ZenohLinkError, open_session, zenoh_config

__all__ = ["ProtocolError", "ZenohLinkError", "ZenohOutputs", "open_session", "zenoh_config"]
