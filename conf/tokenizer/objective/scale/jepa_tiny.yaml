# jepa's settings at scale=tiny (only what differs from tokenizer/objective/jepa.yaml)
terms:
  jepa:
    slices: 64
