# Cross-module and end-to-end tests live here; unit tests sit in each module's test/.
