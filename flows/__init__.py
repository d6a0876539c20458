"""Prefect flows (wiring, task runner, schedules) and the command line above them."""
