"""The `planner` node (issue 4, in progress)."""


def main() -> None:
    raise SystemExit('the planner node is not built yet')
