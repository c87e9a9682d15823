"""Onboard runtime of one robot: wire messages, keys, features and aggregation, policy, the loop."""
