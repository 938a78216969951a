"""What the gateway's core refuses, each with the HTTP status the routes answer it with."""

from __future__ import annotations


class GatewayError(ValueError):
    """A request the model cannot answer; the message names the problem (an HTTP 422)."""


class TooLarge(GatewayError):
    """An uploaded file over a size limit (an HTTP 413)."""


class WrongType(GatewayError):
    """An uploaded file of a content type the gateway does not take (an HTTP 415)."""
