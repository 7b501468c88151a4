"""Reading other implementations' files: the paper authors' JavaScript recordings."""
