"""Errors a run reports to its user in one line (``teleop`` prints them as ``teleop: error: …``)."""

from robots.errors import LinkError


class SessionError(LinkError):
    """A remote half ended for a reason the user must hear: the peer lost, the loop failed."""
