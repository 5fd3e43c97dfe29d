# walt's settings at scale=tiny (only what differs from tokenizer/objective/walt.yaml)
terms:
  align:
    hidden: 32
