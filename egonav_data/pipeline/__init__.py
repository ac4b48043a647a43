"""The composers: ingest and build-vm, the only modules that wire the stages to the store, and
the process pool and pictures they share."""
