"""Tools that drive a running service from outside: ``mdssb demo``, ``mdssb import`` and
``mdssb replay``, written on the client SDK (``clients/python``), and `rig`, a training
rig in software that speaks the live protocol with nothing but Zenoh."""
