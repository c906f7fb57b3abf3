/* The model (up to three cascade stages) and the test pairs, embedded as read-only data (flash
 * on the board). The paths come from the build: -DHOMNET_MODEL_PATH="..." -DHOMNET_PAIRS_PATH="...",
 * and for a cascade of other files -DHOMNET_MODEL2_PATH="..." and -DHOMNET_MODEL3_PATH="..." (a
 * stage not given is empty: its start and end are the same address). */
    .section .rodata.homnet_assets, "a"
    .balign 64
    .global homnet_model_file, homnet_model_file_end
homnet_model_file:
    .incbin HOMNET_MODEL_PATH
homnet_model_file_end:
    .balign 64
    .global homnet_model2_file, homnet_model2_file_end
homnet_model2_file:
#ifdef HOMNET_MODEL2_PATH
    .incbin HOMNET_MODEL2_PATH
#endif
homnet_model2_file_end:
    .balign 64
    .global homnet_model3_file, homnet_model3_file_end
homnet_model3_file:
#ifdef HOMNET_MODEL3_PATH
    .incbin HOMNET_MODEL3_PATH
#endif
homnet_model3_file_end:
    .balign 4
    .global homnet_pairs_file, homnet_pairs_file_end
homnet_pairs_file:
    .incbin HOMNET_PAIRS_PATH
homnet_pairs_file_end:
#if defined(__ELF__)
    .section .note.GNU-stack, "", %progbits
#endif
