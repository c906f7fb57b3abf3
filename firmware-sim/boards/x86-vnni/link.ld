/* Loaded by boot.S at 0x10000 (below 640 KiB, reachable from real mode; at most 512 KiB). */
ENTRY(_start)
SECTIONS
{
    . = 0x10000;
    .text : { KEEP(*(.text.start)) *(.text .text.*) }
    .rodata : { *(.rodata .rodata.*) }
    .data : { *(.data .data.*) *(.got .got.*) }
    __image_end = .;
    /* Above the legacy hole (0xA0000-0xFFFFF: VGA memory and ROMs, where writes are lost and reads
       give 0xff): .bss starts at 1 MiB, so the heap and the arena never straddle it. */
    . = 0x100000;
    .bss (NOLOAD) : ALIGN(64) { __bss_start = .; *(.bss .bss.*) *(COMMON) __bss_end = .; }
    /DISCARD/ : { *(.eh_frame*) *(.note*) *(.comment) *(.interp) *(.dynamic) }
}
ASSERT(__image_end <= 0x90000, "the image does not fit the 512 KiB boot.S loads")
ASSERT(__bss_end <= 0x700000, "the image and its .bss must stay below the stack at 8 MiB")
