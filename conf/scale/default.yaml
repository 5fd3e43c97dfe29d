# @package _global_
# The embedded default: minutes on 2 CPU cores. The component files (world/, world_model/, tokenizer/,
# planner/, ...) hold the default scale's values, so this preset sets nothing; tiny and paper hold only
# what differs from them.
