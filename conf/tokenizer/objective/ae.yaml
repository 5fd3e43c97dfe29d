# @package tokenizer
# ae: the dual-branch autoencoder, trained with L_rec alone (the paper's AE baseline).
objective: ae
task: walt.tasks.TokenizerPretraining
