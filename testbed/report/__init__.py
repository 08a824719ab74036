"""What a solution looks like to a reader: files (`writers`: CSV, MAT, JSON) and figures (`plots`)."""
