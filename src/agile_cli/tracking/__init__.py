"""Training-run tracking: the MCAP rollout log (see ``mcap_log``) and its topic schemas.

Nothing is imported here so that ``import agile_cli.tracking.schemas`` stays cheap.
"""
