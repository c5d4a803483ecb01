"""Camera models shared by the synthetic corpus and the extraction stage."""
