/* QEMU virt: RAM from 0x40000000; the ELF is loaded where it is linked. The profile's 512 MB
   is the region below; the build script checks model + arena + heap against it. */
ENTRY(_start)
MEMORY
{
  RAM : ORIGIN = 0x40080000, LENGTH = 511M
}
SECTIONS
{
  .text : { KEEP(*(.text.boot)) *(.text .text.*) } > RAM
  .rodata : ALIGN(16) { *(.rodata .rodata.*) } > RAM
  .data : ALIGN(16) { *(.data .data.*) } > RAM
  .bss (NOLOAD) : ALIGN(64) { __bss_start = .; *(.bss .bss.*) *(COMMON) . = ALIGN(16); __bss_end = .; } > RAM
  . = ALIGN(16);
  . = . + 0x100000;
  __stack_top = .;
  /DISCARD/ : { *(.comment) *(.note*) *(.eh_frame*) }
}
