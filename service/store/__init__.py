"""Persistence: the engine, the tables, every query, the migrations runner and the
byte codec of stored arrays."""
