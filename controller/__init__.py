"""The controller: the daemon, job runner, digital twin, guard, journal, logs and the CLI."""
