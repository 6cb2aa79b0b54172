"""A run folder's own files, apart from what writes the results: the checkpoint a resume continues from
(`checkpoint`), and the checks that a finished run's files are those its checkpoint recorded (`run_files`).
Nothing here knows about Ray or how the transitions were collected."""
