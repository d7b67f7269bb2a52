"""The co-simulation master: scenarios, algorithms, result sinks, analysis and the CLI."""
