"""Persistence: the engine, the tables and their states, every query, the migrations
runner, the byte codec of stored arrays and the cache of parsed library models."""
