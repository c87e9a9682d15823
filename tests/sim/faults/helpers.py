"""A plan from swarm-file items, for the fault tests."""

from sim.faults import Plan, parse


def plan(*items, n=6):
    return Plan(parse(list(items), n))
