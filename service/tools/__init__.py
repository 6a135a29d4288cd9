"""Command-line tools that talk to a running service through the client SDK: demo,
import and replay."""
