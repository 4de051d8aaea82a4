"""Studies: the staged pipeline from raw logs to a gain file, with its cache of stage records."""
