"""The application: run folders, the command line and the demo, thin over the library."""
