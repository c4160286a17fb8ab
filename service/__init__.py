"""graspdb service: the REST API, storage, and command-line interface over graspcore."""
