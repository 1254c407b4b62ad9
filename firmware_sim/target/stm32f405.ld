/*
 * stm32f405.ld - memory map of the PIL firmware: STM32F405 (QEMU netduinoplus2), 1 MB flash at
 * 0x08000000, 128 kB main SRAM at 0x20000000. The 64 kB core-coupled RAM at 0x10000000 is left
 * unused: QEMU does not model it.
 *
 * RAM from its bottom: the stack, then .data, then .bss. A stack overflow runs below 0x20000000
 * into unmapped memory and faults instead of silently overwriting the controller's state.
 */
MEMORY
{
    FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 1024K
    RAM   (rwx) : ORIGIN = 0x20000000, LENGTH = 128K
}

/* Budget; the measured high-water mark (painted stack) is checked against it by the tests. */
STACK_SIZE = 2K;

ENTRY(reset_handler)

SECTIONS
{
    .isr_vector :
    {
        KEEP(*(.isr_vector))
    } > FLASH

    .text :
    {
        *(.text .text.*)
    } > FLASH

    .rodata :
    {
        *(.rodata .rodata.*)
        /* OSQP's generated workspaces declare every array mutable, but in embedded mode 1
         * (vectors updated, matrices and rho fixed) the problem matrices, the KKT factor and its
         * permutation, rho and the scaling are only ever read: they stay in flash. A store to
         * them would be lost (flash is read-only), which the PIL parity test would catch. */
        *_workspace.o(.data.*_data_P_csc_p .data.*_data_P_csc_i .data.*_data_P_csc_x)
        *_workspace.o(.data.*_data_A_csc_p .data.*_data_A_csc_i .data.*_data_A_csc_x)
        *_workspace.o(.data.*_linsys_L_p .data.*_linsys_L_i .data.*_linsys_L_x)
        *_workspace.o(.data.*_linsys_Dinv .data.*_linsys_P .data.*_linsys_rho_inv_vec)
        *_workspace.o(.data.*_work_rho_vec_val .data.*_work_rho_inv_vec_val)
        *_workspace.o(.data.*_scaling_D_val .data.*_scaling_E_val)
        *_workspace.o(.data.*_scaling_Dinv_val .data.*_scaling_Einv_val)
        . = ALIGN(4);
    } > FLASH

    .stack (NOLOAD) :
    {
        _stack_limit = .;
        . += STACK_SIZE;
        _stack_top = .;
    } > RAM

    .data :
    {
        _sdata = .;
        *(.data .data.*)
        . = ALIGN(4);
        _edata = .;
    } > RAM AT > FLASH
    _sidata = LOADADDR(.data);

    .bss (NOLOAD) :
    {
        _sbss = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(4);
        _ebss = .;
    } > RAM

    /DISCARD/ :
    {
        *(.ARM.exidx* .ARM.extab*)
    }
}
