"""Input side: rigged characters and motion clips, their readers, retargeting, procedural defaults."""
