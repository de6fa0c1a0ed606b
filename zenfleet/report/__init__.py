"""`zenfleet report`: the paper's analyses of grid results as markdown and HTML, beside the paper's numbers."""
