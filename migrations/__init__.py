"""Alembic environment and versions of the service database (shipped in the wheel)."""
