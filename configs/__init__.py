"""Vehicle configurations and column maps shipped with drvid."""
