"""Errors shared by every driver."""


class DeviceMissing(RuntimeError):
    """A configured device is not there (no such port, no camera on the bus, permission denied)."""


class ProtocolError(Exception):
    """Base of protocol errors; raise one of the two subclasses, which say who is to blame."""


class RemoteProtocolError(ProtocolError):
    """The device sent bytes that break the protocol (bad checksum, impossible length): drop and count."""


class LocalProtocolError(ProtocolError):
    """We asked a codec to build something the protocol cannot carry: a bug on our side."""
