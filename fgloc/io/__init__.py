"""Readers and writers: bags, CARMEN logs, TUM trajectories, map_server maps."""
