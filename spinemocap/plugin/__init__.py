"""The plugin machinery: hook specifications, typed records, protocols, the manager and the registry."""
