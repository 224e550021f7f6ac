"""The worked example of docs/own-system.md: a rig of your own, from its logs to a deployed policy."""
