"""Files: run results (JSON/CSV) and figures. The only modules that write to disk."""
