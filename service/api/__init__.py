"""HTTP only: the FastAPI routes, their dependencies, errors and schemas, idempotency,
and forwarding to the instance that labels a live session."""
