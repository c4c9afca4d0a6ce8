"""Recordings: everything on the bus, logged to MCAP, replayed in rerun or back onto the bus."""
