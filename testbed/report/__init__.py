"""What a solution looks like to a reader: files (`writers`: CSV, MAT, JSON) and figures (`plots`);
`incremental` CSV tables written row by row, `progress` bars on stderr."""
