"""The HTTP API: app factory, routes, uploads, problems (RFC 9457) and response schemas."""
