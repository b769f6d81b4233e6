"""End-to-end tests: problems run through the command line and the API."""
