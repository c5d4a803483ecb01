"""The sim-pretrained VLM: labelled renders of the evaluation scenes and the vision pre-training on them."""
