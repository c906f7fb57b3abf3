/* The model and the test pairs, embedded as read-only data (flash on the board). The paths
 * come from the build: -DHOMNET_MODEL_PATH="..." -DHOMNET_PAIRS_PATH="...". */
    .section .rodata.homnet_assets, "a"
    .balign 64
    .global homnet_model_file, homnet_model_file_end
homnet_model_file:
    .incbin HOMNET_MODEL_PATH
homnet_model_file_end:
    .balign 4
    .global homnet_pairs_file, homnet_pairs_file_end
homnet_pairs_file:
    .incbin HOMNET_PAIRS_PATH
homnet_pairs_file_end:
#if defined(__ELF__)
    .section .note.GNU-stack, "", %progbits
#endif
