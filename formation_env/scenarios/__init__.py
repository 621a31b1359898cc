"""Scenarios: the formation task and its references.

The kinematic graph, the built-in scenarios and the scenario files
(``files/*.yaml``).
"""
